"""A search's folder and Optuna journal (``DIR/journal.log``, :mod:`dwmr_stsmc.analysis.tune`):
whether ``DIR`` holds this search or another (``--overwrite``), and how an interrupt leaves
the journal (no trial RUNNING)."""

from __future__ import annotations

import json
import shutil
import signal
import threading
from contextlib import contextmanager
from pathlib import Path

from dwmr_stsmc.analysis import strict_json
from dwmr_stsmc.core.errors import ConfigError

# What a search writes into its folder; ``--overwrite`` removes them first.
TUNE_FILES = ("journal.log", "gains.yaml", "trials.csv", "tune.json", "compare")


def check_out(out: Path, name: str, config: dict, *, overwrite: bool) -> None:
    """:class:`ConfigError` when ``out`` holds another search (a journal without the study
    ``name``, or a search's files without a journal), unless ``overwrite``. The same search
    (its journal holds ``name``) continues."""
    if overwrite:
        return
    held = [n + ("/" if n == "compare" else "") for n in TUNE_FILES if (out / n).exists()]
    if not held:
        return
    theirs = journal_configs(out / "journal.log")
    if name in theirs:
        return
    mine = json.loads(strict_json.dumps(config))
    if theirs:
        other = next(iter(theirs.values()))
        differ = [k for k in {**mine, **other} if other.get(k) != mine.get(k)]
        why = f"its study differs in {', '.join(differ)}"
    else:
        why = "no journal of its study"
    raise ConfigError(f"{out} holds another tune ({', '.join(held)}; {why}): pass --overwrite "
                      "to replace it, or choose another --out")


def journal_configs(path: Path) -> dict[str, dict]:
    """``{study name: its config}`` of the studies in the journal at ``path`` ({} if none)."""
    if not path.is_file():
        return {}
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(path)))
    return {s.study_name: s.user_attrs.get("config") or {}
            for s in optuna.get_all_study_summaries(storage)}


def clear_previous(out: Path) -> None:
    """Remove what a previous search left in ``out``."""
    for name in TUNE_FILES:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


class TuneInterrupted(KeyboardInterrupt):
    """A search interrupted: the trials in flight are failed, so none is left RUNNING, and
    a rerun asks for as many new ones. Its text says so (``dwmr`` prints it, exit 130)."""


def fail(study, asked: list) -> None:
    """Tell every trial of ``asked`` FAIL: a trial left RUNNING in the journal stays so."""
    from optuna.trial import TrialState

    for trial in asked:
        study.tell(trial, state=TrialState.FAIL)


class Interrupts:
    """Ctrl-C during the search: at once while the runs are out (:meth:`at_once`), else at
    the next :meth:`check`, between two of Optuna's journal operations. Interrupted in the
    middle of one, its file lock is left half renamed and the journal cannot be written
    again (not even to fail the trials in flight). In threads other than the main one,
    Python's own handling stays."""

    def __init__(self) -> None:
        self.pending = self.now = False
        self.previous = None

    def __enter__(self) -> "Interrupts":
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)

    def _handler(self, signum, frame) -> None:
        if self.now:
            raise KeyboardInterrupt
        self.pending = True

    def check(self) -> None:
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    @contextmanager
    def at_once(self):
        self.check()
        self.now = True
        try:
            yield
        finally:
            self.now = False


__all__ = ["Interrupts", "TuneInterrupted", "check_out", "clear_previous", "fail",
           "journal_configs"]
