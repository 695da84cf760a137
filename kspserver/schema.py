"""Each emulated procedure's parameter names and kRPC types, read from the `krpc` package's own
pre-generated stubs (`krpc/services/spacecenter.py`, `krpc/services/krpc.py`).

Why from the stubs: the client encodes every call with the types its stubs name, so a server that
decodes with the very same types cannot disagree with it, and nobody here types a signature by hand.
Each stub method calls `self._client._invoke(service, procedure, [args], [param types], return type)`;
this module reads those calls with `ast` and evaluates the type expressions against a
`krpc.types.Types` registry.
"""
from __future__ import annotations

import ast
import functools
import importlib.util
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from krpc.types import Types, TypeBase

__all__ = ["Signature", "signatures", "TYPES", "LEGACY"]

#: the one type registry the server decodes and encodes with
TYPES = Types()


@dataclass(frozen=True)
class Signature:
    """A procedure as the client's stubs call it."""

    service: str
    name: str
    param_names: tuple[str, ...]
    param_types: tuple[TypeBase, ...]
    return_type: TypeBase | None


def _stub_path(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ImportError(f"{module} is missing: install krpc 0.7.0 (pip install 'krpc==0.7.0')")
    return Path(spec.origin)


@functools.lru_cache(maxsize=None)
def signatures(module: str) -> dict[str, Signature]:
    """Every `_invoke` call in stub module `module` ("krpc.services.spacecenter"), by procedure name."""
    with warnings.catch_warnings():  # the stubs' docstrings hold escapes newer Pythons warn about
        warnings.simplefilter("ignore")
        tree = ast.parse(_stub_path(module).read_text())
    fake_self = SimpleNamespace(_client=SimpleNamespace(_types=TYPES))
    out: dict[str, Signature] = {}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "_invoke" and len(node.args) == 5):
            continue
        service, name, args, ptypes, rtype = node.args
        if not (isinstance(service, ast.Constant) and isinstance(name, ast.Constant)):
            continue
        if name.value in out:
            continue
        names = tuple(a.id if isinstance(a, ast.Name) else ast.unparse(a) for a in getattr(args, "elts", []))
        env = {"self": fake_self}
        param_types = tuple(eval(compile(ast.Expression(ptypes), module, "eval"), env))  # noqa: S307 (krpc's own stubs)
        return_type = eval(compile(ast.Expression(rtype), module, "eval"), env)  # noqa: S307
        out[name.value] = Signature(service.value, name.value, names, param_types, return_type)
    return out


def _legacy() -> dict[str, Signature]:
    """Procedures of kRPC 0.5.x servers (the ones KSP runs for KSPDG) that krpc 0.7.0's stubs no
    longer have. KSPDG calls `auto_pilot.engage()` and `disengage()`: a server that declares them in
    `GetServices` gets them added to the client's classes (`krpc.service.merge_service`)."""
    ap = TYPES.class_type("SpaceCenter", "AutoPilot")
    return {name: Signature("SpaceCenter", name, ("this",), (ap,), None)
            for name in ("AutoPilot_Engage", "AutoPilot_Disengage", "AutoPilot_Wait")}


#: kRPC 0.5.x procedures the server declares beyond the stubs (by procedure name)
LEGACY: dict[str, Signature] = _legacy()
