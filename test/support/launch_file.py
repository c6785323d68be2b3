"""The nodes of a launch file as ``ros2 launch`` would start them, read from its source with
``ast`` (there is no ``launch`` package here): for each ``Node(...)`` its package,
executable, name, namespace, parameters (the YAML files' ``ros__parameters`` for the node,
then the dicts over them) and remappings, with the launch arguments at their defaults or as
given. It evaluates what the package's launch files use -- ``LaunchConfiguration``,
``PathJoinSubstitution``, ``FindPackageShare``, ``ParameterValue``, ``IfCondition``, lists
of substitutions (concatenated), names bound in the file -- and refuses anything else, so a
launch file it cannot read fails the test instead of being read wrong.
"""

from __future__ import annotations

import ast
from pathlib import Path

import yaml

from .paths import ROOT


class _Text(str):
    """A string that stays a string parameter (``ParameterValue(..., value_type=str)``);
    launch_ros reads other substituted strings as YAML (``"5.0"`` -> 5.0)."""


class LaunchFile:
    def __init__(self, path: Path, **arguments: str) -> None:
        self.path = Path(path)
        self.tree = ast.parse(self.path.read_text())
        self.bindings: dict[str, ast.expr] = {}
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                    and isinstance(node.targets[0], ast.Name):
                self.bindings[node.targets[0].id] = node.value
        self.defaults = {self._text(c.args[0]): self._text(self._keyword(c, "default_value"))
                         for c in self._calls("DeclareLaunchArgument")}
        unknown = set(arguments) - set(self.defaults)
        if unknown:
            raise AssertionError(f"{self.path.name} declares no argument {sorted(unknown)}")
        self.arguments = {**self.defaults, **arguments}

    def function(self, name: str):
        """A module-level function of the file, compiled on its own (its body may use only
        builtins and the file's module-level constants)."""
        (fn,) = [n for n in self.tree.body if isinstance(n, ast.FunctionDef) and n.name == name]
        scope = {k: self._value(v) for k, v in self.bindings.items()
                 if k.isupper() and isinstance(v, ast.Constant)}
        exec(compile(ast.Module(body=[fn], type_ignores=[]), str(self.path), "exec"), scope)
        return scope[name]

    def nodes(self) -> list[dict]:
        """Each ``Node(...)`` whose condition holds, as a dict (see the module docstring)."""
        out = []
        for call in self._calls("Node"):
            kw = {k.arg: k.value for k in call.keywords}
            if "condition" in kw and not self._value(kw["condition"]):
                continue
            name = self._text(kw["name"])
            params: dict = {}
            for item in self._value(kw.get("parameters", ast.List(elts=[]))):
                params.update(self._params_file(item, name) if isinstance(item, str)
                              and not isinstance(item, _Text) else
                              {k: _typed(v) for k, v in item.items()})
            remaps = {self._text(t.elts[0]): self._text(t.elts[1])
                      for t in (kw["remappings"].elts if "remappings" in kw else [])}
            out.append({"package": self._text(kw["package"]),
                        "executable": self._text(kw["executable"]), "name": name,
                        "namespace": self._text(kw["namespace"]) if "namespace" in kw else "",
                        "parameters": params, "remappings": remaps})
        return out

    def node(self, executable: str) -> dict:
        (found,) = [n for n in self.nodes() if n["executable"] == executable]
        return found

    # --- evaluation -------------------------------------------------------------------
    def _calls(self, func: str) -> list[ast.Call]:
        return [n for n in ast.walk(self.tree) if isinstance(n, ast.Call)
                and getattr(n.func, "id", None) == func]

    @staticmethod
    def _keyword(call: ast.Call, name: str) -> ast.expr:
        return next(k.value for k in call.keywords if k.arg == name)

    def _text(self, node) -> str:
        value = self._value(node)
        return "".join(map(str, value)) if isinstance(value, list) else str(value)

    def _value(self, node):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name) and node.id in self.bindings:
            return self._value(self.bindings[node.id])
        if isinstance(node, (ast.List, ast.Tuple)):
            return [self._value(e) for e in node.elts]
        if isinstance(node, ast.Dict):
            return {self._value(k): self._value(v)
                    for k, v in zip(node.keys, node.values, strict=True)}
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            func, args = node.func.id, node.args
            if func == "LaunchConfiguration":
                return self.arguments[self._text(args[0])]
            if func == "PathJoinSubstitution":
                return "/".join(self._text(a) for a in args[0].elts)
            if func == "FindPackageShare" and self._text(args[0]) == "dwmr_stsmc":
                return str(ROOT)          # setup.py installs config/ into share/dwmr_stsmc
            if func == "ParameterValue":
                return _Text(self._text(args[0]))
            if func == "IfCondition":
                return self._text(args[0]).strip().lower() in ("true", "1")
        raise AssertionError(f"{self.path.name}:{getattr(node, 'lineno', '?')}: cannot read "
                             f"{ast.unparse(node)}")

    @staticmethod
    def _params_file(path: str, node_name: str) -> dict:
        data = yaml.safe_load(Path(path).read_text())
        return {**data.get("/**", {}).get("ros__parameters", {}),
                **data.get(node_name, {}).get("ros__parameters", {})}


def _typed(value):
    """A parameter value as launch_ros gives it to the node: substituted text read as YAML
    unless it is a ``ParameterValue`` of type str."""
    if isinstance(value, _Text):
        return str(value)
    if isinstance(value, list):
        value = "".join(map(str, value))
    return yaml.safe_load(value) if isinstance(value, str) else value


def robot_launch(**arguments: str) -> LaunchFile:
    """``launch/robot.launch.py`` with ``arguments`` (``robot_ns="r2"`` ...)."""
    return LaunchFile(ROOT / "launch" / "robot.launch.py", **arguments)
