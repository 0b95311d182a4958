"""The packages' boundaries: each package takes from another only its public names (the
package itself and its ``toolkit`` module), never a private module, so that a module can
move inside a package without breaking its siblings."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mrhs_jax", "identification", "mrhs_cli")


def _private_imports(pkg: str) -> list[str]:
    out = []
    for f in sorted((ROOT / pkg).glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                other, _, mod = node.module.partition(".")
                if other in PACKAGES and other != pkg and mod.startswith("_"):
                    out.append(f"{f.relative_to(ROOT)}:{node.lineno}: from {node.module} import ...")
            if isinstance(node, ast.Import):
                for a in node.names:
                    other, _, mod = a.name.partition(".")
                    if other in PACKAGES and other != pkg and mod.startswith("_"):
                        out.append(f"{f.relative_to(ROOT)}:{node.lineno}: import {a.name}")
    return out


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_package_imports_anothers_private_module(pkg):
    assert _private_imports(pkg) == []


def test_the_toolkits_names_exist():
    import identification.toolkit
    import mrhs_jax.toolkit

    for mod in (mrhs_jax.toolkit, identification.toolkit):
        names = [n for n in dir(mod) if not n.startswith("_")]
        assert len(names) >= 9 and all(getattr(mod, n) is not None for n in names)
