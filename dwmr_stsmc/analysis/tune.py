"""A search of a controller's gains with Optuna against a Monte Carlo set of robots
(``dwmr tune``, :mod:`dwmr_stsmc.cli.tune`).

    dwmr tune --trajectory C2 --controller stsmc --trials 200 --runs-per-trial 32 \\
        [--vary NAME=LO:HI ...] [--set NAME=VALUE ...] [--scheduler tcp://HOST:PORT] --out DIR

- **Validation set.** The robots of a study (:class:`~dwmr_stsmc.analysis.study.spec.StudySpec`)
  of ``--runs-per-trial`` robots sampled from ``--vary`` with ``--seed``: the same robots
  for every trial, so trials differ by their gains only (common random numbers).
- **Objective** (minimised): ``p95(e_rms) + weight * median(tv_v + tv_w)`` over the
  validation set, in m: the 95th percentile of the RMS position error plus the chattering
  as the total variation of both commands per second. The default weight, 1e-3 m per
  m/s^2 (or rad/s^2), prices a total variation of 1 rad/s^2 like 1 mm of p95 error: a
  quarter of the paper's real-robot STSMC error on C1 (4.1 mm), while a smooth command on
  C1/C2 varies by a few 0.01 per second (its ramp-in), so only real chattering weighs.
  A run whose figures are not finite counts as an error of 1 km.
- **Condition (26).** STSMC gains that violate (26) on the trajectory's envelope are
  pruned (``TrialPruned``) before anything runs: the bounds (24) are estimated
  (:func:`dwmr_stsmc.core.gains.estimate_bounds`) on the trajectory without its ramp-in
  (the steady state that (26) is about) over |x_e|, |y_e| <= 5 mm, |theta_e| <= 0.01 rad,
  |dw_c/dt| <= 0.02 rad/s^2 (:data:`ENVELOPE`, where the paper's gains hold on C1 and C2:
  README, Table 1). The baselines have no such condition.
- **Search.** Optuna's TPE sampler with ``--seed``; the paper's gains are trial 0. Trials
  are asked ``--parallel`` at a time and their runs sent together, in chunks, through the
  same local pool or Dask cluster as a study, then told in the order asked: the same seed
  and ``--parallel`` give the same trials on any backend. The study lives in Optuna's
  journal file ``DIR/journal.log`` (``JournalStorage(JournalFileBackend)``), so a rerun
  continues it and several processes on a shared folder work on one study; ``--trials`` is
  the total of finished trials.
- **Output.** ``DIR/gains.yaml``, the best gains in the controller node's
  ``ros__parameters`` form (every gain of the kind by the node's parameter names; ``ros2 run
  dwmr_stsmc controller --ros-args --params-file gains.yaml``, or ``dwmr study
  --params-file gains.yaml``); ``DIR/trials.csv``; ``DIR/tune.json``; and ``DIR/compare/``,
  a study of the tuned gains against the paper's on fresh robots (seed ``--seed`` + 1).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis import strict_json
from dwmr_stsmc.analysis.batch_pool import MAX_CHUNK, chunk_size, engine_task, open_backend
from dwmr_stsmc.analysis.study import chunk_key, run_study
from dwmr_stsmc.analysis.study.spec import StudySpec, Variant
from dwmr_stsmc.analysis.tune_journal import (
    Interrupts,
    TuneInterrupted,
    check_out,
    clear_previous,
    fail,
)
from dwmr_stsmc.core.controllers import controller_kind, gains_for
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.gains import Envelope, check_gains, estimate_bounds

# Search ranges, log-uniform (the gains are scale parameters): generous around the paper's.
SEARCH_SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "stsmc": {"k1": (0.2, 10.0), "k2": (0.5, 50.0), "k3": (0.2, 20.0), "a_v": (0.05, 5.0),
              "b_v": (0.01, 2.0), "a_w": (0.05, 5.0), "b_w": (0.01, 2.0)},
    "fosmc_bl": {"k1": (0.2, 10.0), "k2": (0.5, 50.0), "k3": (0.2, 20.0),
                 "rho_v": (0.2, 2.1), "rho_w": (0.2, 5.24), "eps_v": (1e-3, 1.0),
                 "eps_w": (1e-3, 1.0)},
    "kanayama": {"kx": (0.2, 10.0), "ky": (0.5, 100.0), "ktheta": (0.2, 20.0)},
}
# Where condition (26) is asked to hold (see the module docstring).
ENVELOPE = Envelope(x_e=0.005, y_e=0.005, theta_e=0.01, wc_dot=0.02)
DEFAULT_WEIGHT = 1e-3
NOT_FINITE_ERROR = 1e3     # m: the e_rms a non-finite run counts as
COMPARE_SEED_OFFSET = 1


class _Samples:
    """The distinct reference samples of a trajectory as a trajectory (``sample(i)``), so
    the bounds of a circle (one distinct sample) are estimated once, not 120 times."""

    def __init__(self, traj, times) -> None:
        seen = {}
        for t in times:
            r = traj.sample(float(t))
            seen.setdefault((r.v, r.w, r.dv, r.dw), r)
        self.samples = list(seen.values())

    def sample(self, i: float):
        return self.samples[int(i)]


def condition_26(exp, samples: _Samples) -> dict | None:
    """``None`` if the STSMC gains of ``exp`` satisfy (26) on :data:`ENVELOPE` (or the
    kind has no such condition), else ``{channel: GainCheck}`` of the violating channels."""
    g = exp.gains
    if exp.controller != "stsmc":
        return None
    vb, wb = estimate_bounds(samples, k1=g.k1, k2=g.k2, k3=g.k3, envelope=ENVELOPE,
                             times=range(len(samples.samples)))
    checks = check_gains(g.a_v, g.b_v, g.a_w, g.b_w, vb, wb)
    bad = {ch: c for ch, c in checks.items() if not c.ok}
    return bad or None


def prune_unless_26(exp, samples: _Samples) -> None:
    """``optuna.TrialPruned`` (saying which channel needs what) if the gains of ``exp``
    violate (26) on :data:`ENVELOPE`."""
    bad = condition_26(exp, samples)
    if bad:
        import optuna

        reasons = "; ".join(f"{ch}: b >= {c.b_min:.3g}, a >= {c.a_min:.3g}"
                            for ch, c in bad.items())
        raise optuna.TrialPruned(f"condition (26): {reasons}")


def objective(metrics, weight: float) -> tuple[float, float, float]:
    """``(value, p95 e_rms, median chattering)`` of a trial's runs (module docstring)."""
    e = np.array([m["e_rms"] for m in metrics], dtype=float)
    e = np.where(np.isfinite(e), e, NOT_FINITE_ERROR)
    chatter = np.array([m["tv_v"] + m["tv_w"] for m in metrics], dtype=float)
    chatter = np.where(np.isfinite(chatter), chatter, 1e6)
    p95, med = float(np.percentile(e, 95)), float(np.median(chatter))
    return p95 + weight * med, p95, med


def _optuna():
    try:
        import optuna
    except ImportError as err:
        raise ConfigError("dwmr tune needs Optuna: pip install 'dwmr_stsmc[study]'") from err
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def study_name(config: dict) -> str:
    """The Optuna study's name: a hash of what the objective depends on."""
    text = json.dumps(config, sort_keys=True, default=repr)
    return "dwmr-tune-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def tune(*, trajectory: str, kind: str, trials: int, runs_per_trial: int, out: Path,
         vary=(), settings=(), profile: str = "nominal", duration: float = 60.0,
         seed: int = 0, weight: float = DEFAULT_WEIGHT, parallel: int = 8,
         workers: int | None = None, scheduler: str | None = None, compare_runs: int = 1000,
         enqueue=(), progress=None, overwrite: bool = False) -> dict:
    """Run (or continue) the search into ``out``; the summary (also ``out/tune.json``).
    ``enqueue``: gains to try first, after the paper's. ``out`` holding another search is
    refused unless ``overwrite`` (:func:`check_out`)."""
    optuna = _optuna()
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    kind = controller_kind(kind)
    fixed = dict(settings)
    space = {name: bounds for name, bounds in SEARCH_SPACES[kind].items()
             if f"controller.{name}" not in fixed}
    if not space:
        raise ConfigError(f"every gain of {kind} is fixed by --set: nothing to tune")
    for name, value in (("--trials", trials), ("--runs-per-trial", runs_per_trial),
                        ("--parallel", parallel), ("--compare-runs", compare_runs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name ==
                                                                             "--compare-runs"
                                                                             else 1):
            raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
    if not (math.isfinite(weight) and weight >= 0):
        raise ConfigError(f"--weight must be finite and >= 0, got {weight}")
    base = StudySpec(trajectories=(trajectory,), controllers=(Variant(kind, kind),),
                     runs=runs_per_trial, duration=duration, seed=seed, profile=profile,
                     vary=tuple(vary), settings=tuple(fixed.items()))
    paper_exp = base.rows()[0][3]               # checks every field before anything runs
    samples = _Samples(replace(paper_exp.trajectory, ramp_in=False).build(),
                       np.arange(0.0, min(duration, 60.0), 0.5))
    config = {"trajectory": trajectory, "controller": kind, "runs_per_trial": runs_per_trial,
              "vary": [v.text() for v in vary], "settings": sorted(fixed.items()),
              "profile": profile, "duration": duration, "seed": seed, "weight": weight,
              "space": space, "envelope": asdict(ENVELOPE)}
    out = Path(out)
    name = study_name(config)
    check_out(out, name, config, overwrite=overwrite)
    backend = open_backend(workers=workers, scheduler=scheduler)
    out.mkdir(parents=True, exist_ok=True)
    if overwrite:
        clear_previous(out)
    storage = JournalStorage(JournalFileBackend(str(out / "journal.log")))
    existing = len(optuna.load_study(study_name=name, storage=storage).trials) \
        if name in {s.study_name for s in optuna.get_all_study_summaries(storage)} else 0
    sampler = optuna.samplers.TPESampler(seed=seed + existing)
    study = optuna.create_study(study_name=name, storage=storage, sampler=sampler,
                                direction="minimize", load_if_exists=True)
    study.set_user_attr("config", strict_json.plain(config))
    if existing == 0:
        paper = {n: getattr(paper_exp.gains, n) for n in space}
        study.enqueue_trial(paper, user_attrs={"origin": "paper"})
        for extra in enqueue:
            study.enqueue_trial({n: v for n, v in extra.items() if n in space},
                                user_attrs={"origin": "given"})
    t0 = time.perf_counter()

    def finished() -> int:
        return sum(t.state in (TrialState.COMPLETE, TrialState.PRUNED)
                   for t in study.get_trials(deepcopy=False))

    backend_name = backend.name      # while the backend is open (a cluster's client)
    with backend, Interrupts() as interrupts:
        while finished() < trials:
            asked: list = []        # asked and not yet told: failed if the round breaks off
            try:
                interrupts.check()
                batch = []
                while len(batch) < min(parallel, trials - finished()):
                    trial = study.ask()
                    asked.append(trial)
                    params = {n: trial.suggest_float(n, lo, hi, log=True)
                              for n, (lo, hi) in space.items()}
                    variant = Variant(kind, kind, tuple((f"controller.{n}", v)
                                                        for n, v in params.items()))
                    spec = replace(base, controllers=(variant,))
                    exps = [row[3] for row in spec.rows()]
                    try:
                        prune_unless_26(exps[0], samples)
                    except optuna.TrialPruned as pruned:
                        trial.set_user_attr("pruned", str(pruned))
                        study.tell(trial, state=TrialState.PRUNED)
                        asked.remove(trial)
                        continue
                    batch.append((trial, exps))
                if not batch:
                    continue
                runs = [exp for _, exps in batch for exp in exps]
                size = chunk_size(len(runs), backend.workers, max_chunk=MAX_CHUNK)
                chunks = [runs[i:i + size] for i in range(0, len(runs), size)]
                parts: list = [None] * len(chunks)

                def keep(i, metrics, parts=parts):
                    parts[i] = metrics

                with interrupts.at_once():
                    backend.run(engine_task, chunks, keep,
                                keys=[chunk_key(c, "batch") for c in chunks], engine="batch")
                metrics = [m for part in parts for m in part]
                for j, (trial, _) in enumerate(batch):
                    mine = metrics[j * runs_per_trial:(j + 1) * runs_per_trial]
                    value, p95, chatter = objective(mine, weight)
                    trial.set_user_attr("e_rms_p95", p95)
                    trial.set_user_attr("chatter_median", chatter)
                    trial.set_user_attr("diverged", int(sum(bool(m["diverged"]) for m in mine)))
                    study.tell(trial, value)
                    asked.remove(trial)
                interrupts.check()
            except BaseException as err:
                fail(study, asked)
                if isinstance(err, KeyboardInterrupt):
                    raise TuneInterrupted(
                        f"interrupted: the {len(asked)} trial(s) in flight are marked FAIL "
                        f"in {out / 'journal.log'} ({finished()} of {trials} finished); "
                        "the same command continues the study") from None
                raise
            if progress is not None:
                done = finished()
                best = study.best_value if any(t.state == TrialState.COMPLETE
                                               for t in study.get_trials(deepcopy=False)) \
                    else math.nan
                progress.write(f"tune: {done}/{trials} trials, best {best:.4g}, "
                               f"{time.perf_counter() - t0:.0f} s\n")
                progress.flush()
    wall = time.perf_counter() - t0
    trials_all = study.get_trials(deepcopy=False)
    complete = [t for t in trials_all if t.state == TrialState.COMPLETE]
    if not complete:
        raise ConfigError("every trial was pruned by condition (26): widen the search or the "
                          "envelope")
    best = study.best_trial
    write_trials(trials_all, space, out / "trials.csv")
    tuned = {f"controller.{n}": v for n, v in best.params.items()}
    gains_path = write_gains(kind, {**_controller_fixed(fixed), **best.params}, out / "gains.yaml",
                             note=f"dwmr tune: trial {best.number} of study {name}, objective "
                                  f"{best.value:.6g} m (p95 e_rms "
                                  f"{best.user_attrs['e_rms_p95']:.4g} m + {weight:g} x median "
                                  f"chattering {best.user_attrs['chatter_median']:.4g})")
    summary = {"study": name, "trials": len(trials_all), "complete": len(complete),
               "pruned": sum(t.state == TrialState.PRUNED for t in trials_all),
               "best": {"number": best.number, "value": best.value, "params": best.params,
                        **best.user_attrs},
               "paper": _paper_trial(trials_all), "weight": weight,
               "envelope": asdict(ENVELOPE), "wall_s": wall, "backend": backend_name,
               "gains": str(gains_path), "config": strict_json.plain(config)}
    if compare_runs:
        compare = replace(base, runs=compare_runs, seed=seed + COMPARE_SEED_OFFSET,
                          controllers=(Variant("paper", kind),
                                       Variant("tuned", kind, tuple(tuned.items()))))
        # compare/ is this search's own: check_out has guarded the folder.
        result = run_study(compare, out / "compare", workers=workers, scheduler=scheduler,
                           progress=progress, overwrite=True)
        summary["compare"] = {label: {k: result["controllers"][label][k]
                                      for k in ("e_rms", "theta_rms", "tv_v", "tv_w",
                                                "diverged")}
                              for label in ("paper", "tuned")}
        summary["compare"]["seed"] = compare.seed
        summary["compare"]["runs"] = compare_runs
    summary = strict_json.plain(summary)
    (out / "tune.json").write_text(strict_json.dumps(summary, indent=2))
    return summary


def _controller_fixed(fixed: dict) -> dict:
    return {k.split(".", 1)[1]: v for k, v in fixed.items() if k.startswith("controller.")}


def _paper_trial(trials) -> dict | None:
    for t in trials:
        if t.user_attrs.get("origin") == "paper":
            return {"number": t.number, "state": t.state.name, "value": t.value,
                    **{k: v for k, v in t.user_attrs.items() if k != "origin"}}
    return None


def write_trials(trials, space, path: Path) -> None:
    names = list(space)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["number", "state", "value", *names, "e_rms_p95", "chatter_median",
                    "diverged", "origin", "pruned"])
        for t in trials:
            a = t.user_attrs
            w.writerow([t.number, t.state.name, "" if t.value is None else t.value,
                        *(t.params.get(n, "") for n in names), a.get("e_rms_p95", ""),
                        a.get("chatter_median", ""), a.get("diverged", ""),
                        a.get("origin", "search"), a.get("pruned", "")])


def node_parameters(kind: str, gains: dict) -> dict:
    """Every gain of ``kind`` (its gains record, defaults for the rest) by the controller
    node's parameter names, and ``controller: kind``."""
    record = gains_for(kind, gains)
    return {"controller": kind, **asdict(record)}


def write_gains(kind: str, gains: dict, path: Path, *, note: str = "") -> Path:
    """``gains.yaml`` in the controller node's ``ros__parameters`` form."""
    import yaml

    doc = {"controller": {"ros__parameters": node_parameters(kind, gains)}}
    header = (f"# {note}\n" if note else "") + (
        "# ros2 run dwmr_stsmc controller --ros-args --params-file gains.yaml\n"
        "# dwmr study --params-file gains.yaml ... (also dwmr table, dwmr experiment)\n")
    path.write_text(header + yaml.safe_dump(doc, sort_keys=False))
    return path
