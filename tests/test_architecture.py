"""The README's architecture picture, checked against the imports of every module (ast, no import run)."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("worm_env", "agents", "train", "eval", "sysid", "benchmarks", "sweep", "design")
NAMESPACE = "worm_pipe."  # the installed names of the application packages (README, Packaging)
RL_STACK = ("gymnasium", "stable_baselines3", "torch", "matplotlib")
# the core: pure functions of (params, state, input) and file formats; no RL stack, no plotting
CORE = {"worm_env", "worm_env.errors", "worm_env.precision", "worm_env.resources", "worm_env.metrics",
        "worm_env.waveforms", "worm_env.config", "worm_env.simulate", "worm_env.measured_run", "worm_env.core",
        "worm_env.reference"}
ENV_LAYER = {"worm_env.registration", "worm_env.env", "worm_env.batch", "worm_env.vec_env", "worm_env.vector_env",
             "worm_env.render"}
FORBIDDEN = {  # layer -> what it may never import (each imports only layers below it)
    "worm_env": ("agents", "train", "eval", "sysid", "benchmarks", "sweep", "design"),
    "agents": ("train", "eval", "sysid", "benchmarks", "sweep", "design"),
    "sysid": ("agents", "train", "eval", "benchmarks", "sweep", "design", *ENV_LAYER),
    "design": ("train", "eval", "benchmarks", "sweep"),
    "train": ("eval", "sysid", "benchmarks", "sweep"),
    "eval": ("train", "sysid", "benchmarks", "sweep"),
}


def _name(mod: str) -> str:
    return mod[len(NAMESPACE):] if mod.startswith(NAMESPACE) else mod


def _modules():
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(_name(a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            base = _name(node.module)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from worm_env import env`
    return out


def _hits(imports: set[str], banned) -> list[str]:
    return sorted(i for i in imports if any(i == b or i.startswith(b + ".") for b in banned))


MODULES = list(_modules())


@pytest.mark.parametrize("mod, path", MODULES, ids=[m for m, _ in MODULES])
def test_layer_rules(mod, path):
    imports = _imports(path)
    layer = mod.split(".")[0]
    assert not _hits(imports, FORBIDDEN.get(layer, ())), f"{mod} imports a layer above it"
    if mod.startswith("worm_env.physics"):
        own = {i for i in imports if i.split(".")[0] in PACKAGES}
        assert all(i.startswith("worm_env.physics") for i in own), f"physics imports {own}"
    if mod.startswith("worm_env.physics") or mod in CORE - {"worm_env"}:
        assert not _hits(imports, RL_STACK), f"{mod} is core and imports {_hits(imports, RL_STACK)}"
        assert not _hits(imports, ENV_LAYER), f"{mod} is core and imports the env layer"


def test_the_picture_names_every_layer():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    pic = text[text.index("## Architecture"):]
    for word in ("worm_env/physics", "worm_env.core", "worm_env.env", "agents/", "sysid/", "train/", "eval/",
                 "benchmarks/", "configs/"):
        assert word in pic
