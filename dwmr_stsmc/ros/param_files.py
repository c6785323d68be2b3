"""Parameters given to a node that do not apply to it, and the params files themselves.

A misspelt parameter (``odom_timout``, ``k_1``) or a misspelt node name in a params file
would otherwise start the node on its defaults without a word. :func:`check_parameters`
reports every parameter override the node does not declare, with the closest declared
name, and every params file none of whose sections applies to the node (matched as rcl
matches them); with ``strict_parameters`` the node refuses to start instead.
:func:`load_params_file` reads a file before ``rclpy.init()`` so that a missing or broken
one is one line, not rcl's traceback. Pure except for the node passed in.
"""

from __future__ import annotations

import difflib
import re
import sys

import yaml

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.ros.params import STRICT_PARAMETERS, declare

_command_line: list[str] | None = None   # what run_node gave rclpy.init() (sys.argv if None)


def remember_command_line(argv: list[str]) -> None:
    """Keep the command line :func:`dwmr_stsmc.ros.process.runtime.run_node` starts rclpy with."""
    global _command_line
    _command_line = list(argv)


def command_line() -> list[str]:
    """The command line this process's node was started with (its ROS arguments)."""
    return list(sys.argv if _command_line is None else _command_line)


# --- parameters given but not declared, params files for other nodes ------------------

def unknown_parameters(given, declared) -> list[str]:
    """One message per name of ``given`` that is not in ``declared``, with the closest
    declared name (``unknown parameter 'odom_timout' (did you mean 'odom_timeout'?)``)."""
    declared = sorted(declared)
    out = []
    for name in sorted(set(given) - set(declared)):
        close = difflib.get_close_matches(name, declared, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        out.append(f"unknown parameter '{name}'{hint}")
    return out


def params_files(argv) -> list[str]:
    """The files of ``--params-file`` among the ROS arguments of a command line (those
    after ``--ros-args``, up to ``--``), in order."""
    files, in_ros, args = [], False, list(argv or [])
    for i, arg in enumerate(args):
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file" and i + 1 < len(args):
            files.append(args[i + 1])
    return files


def load_params_file(path: str):
    """A params file's YAML document, or :class:`ConfigError` saying in one line why not
    (``params file X: no such file``, ``params file X: invalid YAML at line 3: ...``)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise ConfigError(f"params file {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"params file {path}: is a directory") from None
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        raise ConfigError(f"params file {path}: cannot read it: {reason}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err)
        raise ConfigError(f"params file {path}: invalid YAML{where}: "
                          f"{' '.join(str(problem).split())}") from None


def params_file_sections(doc) -> list[str]:
    """The node sections of a params file: the key paths down to ``ros__parameters``
    (``controller``, ``/robot/controller``, ``/**``; nested namespaces joined by ``/``)."""
    out: list[str] = []

    def walk(node, path):
        if not isinstance(node, dict):
            return
        for key, value in node.items():
            if key == "ros__parameters":
                out.append("/".join(path))
            else:
                walk(value, [*path, str(key).strip("/")] if path else [str(key)])

    walk(doc, [])
    return out


def section_applies(section: str, node_fqn: str) -> bool:
    """Whether a params-file section applies to the node ``node_fqn`` (``/ns/name``), as rcl
    matches them: a relative name is absolute from ``/``; ``*`` is one name token, ``**``
    any number of them (none too)."""
    tokens = [t for t in section.strip("/").split("/") if t]
    pattern = "".join("(?:/[^/]+)*" if t == "**" else "/[^/]+" if t == "*"
                      else "/" + re.escape(t) for t in tokens)
    return re.fullmatch(pattern, node_fqn) is not None


def unmatched_params_file(path: str, doc, node_fqn: str) -> str | None:
    """A message when no section of the params file ``path`` applies to ``node_fqn`` (a
    misspelt node name), naming its sections and the closest one; ``None`` when one does.
    A file with sections for other nodes beside one for this node is a launch-wide file."""
    sections = params_file_sections(doc)
    if any(section_applies(s, node_fqn) for s in sections):
        return None
    name = node_fqn.rsplit("/", 1)[-1]
    if not sections:
        return (f"params file {path} has no node section with ros__parameters: nothing in it "
                f"applies to {node_fqn}")
    last = {s.rsplit("/", 1)[-1]: s for s in sections}
    close = difflib.get_close_matches(name, list(last), n=1)
    hint = f" -- '{last[close[0]]}' misspelt?" if close else ""
    return f"params file {path} has no section for {node_fqn} (its sections: " \
           f"{', '.join(sections)}{hint})"


def check_parameters(node, argv=None) -> list[str]:
    """Report what was given to ``node`` and does not apply to it; call it after the node's
    last :func:`declare`, before it acts on its parameters.

    Every parameter override (params files, ``-p``) the node does not declare, and every
    params file of ``argv`` (default: the command line the node runs with,
    :func:`command_line`) none of whose sections applies to it, is
    one warning line ending in ``ignored``. With the node's ``strict_parameters`` (declared
    here, read-only) they are one :class:`ConfigError` instead: the node does not start.
    Returns the messages.
    """
    if not node.has_parameter("strict_parameters"):
        declare(node, {"strict_parameters": STRICT_PARAMETERS}, read_only={"strict_parameters"})
    strict = bool(node.get_parameter("strict_parameters").value)
    if argv is None:
        argv = command_line()
    declared = node.list_parameters([], 0).names
    problems = unknown_parameters(getattr(node, "_parameter_overrides", {}), declared)
    fqn = node.get_fully_qualified_name()
    for path in params_files(argv):
        try:
            doc = load_params_file(path)
        except ConfigError:
            continue       # rclpy.init() read it, so it is there; a change since is not ours
        message = unmatched_params_file(path, doc, fqn)
        if message:
            problems.append(message)
    node._dwmr_parameters_checked = True
    if problems and strict:
        raise ConfigError("strict_parameters: " + "; ".join(problems))
    for message in problems:
        node.get_logger().warning(f"{message}: ignored")
    return problems
