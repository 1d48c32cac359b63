"""Move the application packages under one installed namespace: `agents` -> `worm_pipe.agents`, ...

    python tools/namespace.py            # rewrite the tree (idempotent: a second run changes nothing)
    python tools/namespace.py --check    # exit 1 and list the files that a run would change

Why: a wheel must not claim generic top-level names (`train`, `eval`, `agents`, ...) in
site-packages. The folders stay where they are (the repository's visible layout); pyproject's
`package-dir` maps `worm_pipe.<name>` onto `<name>/`, and every import, entry point, `python -m`
string and doc reference is rewritten to the namespaced name. `worm_env` keeps its name: it is the
Gymnasium plugin name (`gym.make("worm_env:WormPipe-v0")`, rl_zoo3's `--gym-packages worm_env`).

The rewrite is driven by the modules found on disk, so running it again after other branches are
merged (new modules, a new `sweep/` package) namespaces them too.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = "worm_pipe"
APPS = ("agents", "train", "eval", "sysid", "benchmarks", "sweep", "design")  # those present are moved
CORE_PACKAGES = ("worm_env", "worm_env.physics", "worm_env.configs")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".cfg", ".txt", ".yaml", ".yml"}
TEXT_NAMES = {"Makefile", "run"}
SKIP_DIRS = {".git", ".venv", "build", "dist", "__pycache__", ".pytest_cache", ".ruff_cache", "runs", "out"}
BLOCK_BEGIN = "# BEGIN packages (written by tools/namespace.py)"
BLOCK_END = "# END packages"


def present_apps() -> list[str]:
    return [a for a in APPS if (REPO / a / "__init__.py").is_file()]


def app_packages(apps: list[str]) -> list[str]:
    """Every package (folder with __init__.py) of the apps, by its source name: agents, sysid.x, ..."""
    out = []
    for app in apps:
        for init in sorted((REPO / app).rglob("__init__.py")):
            out.append(".".join(init.parent.relative_to(REPO).parts))
    return out


def app_modules(apps: list[str]) -> list[str]:
    """Every module and package of the apps by dotted source name, longest first (for the regex)."""
    mods = set(app_packages(apps))
    for app in apps:
        for path in (REPO / app).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            if parts[-1] != "__init__":
                mods.add(".".join(parts))
    return sorted(mods, key=len, reverse=True)


def _rewriter(apps: list[str]):
    apps_alt = "|".join(map(re.escape, apps))
    mods_alt = "|".join(map(re.escape, app_modules(apps)))
    # `from agents.x import` / `from agents import`, `import agents.x as y`
    from_re = re.compile(rf"(?m)^(\s*)from ({apps_alt})(\.[\w.]+)?(\s+import\b)")
    import_re = re.compile(rf"(?m)^(\s*)import ({apps_alt})(\.[\w.]+)?(\s+as\b)")
    # a dotted module path anywhere else: "agents.sb3", python -m eval.payoff, "benchmarks.bench:main"
    dotted_re = re.compile(rf"(?<![\w./-])({mods_alt})(?![\w])") if mods_alt else None

    def rewrite(text: str) -> str:
        text = from_re.sub(lambda m: f"{m[1]}from {NAMESPACE}.{m[2]}{m[3] or ''}{m[4]}", text)
        text = import_re.sub(lambda m: f"{m[1]}import {NAMESPACE}.{m[2]}{m[3] or ''}{m[4]}", text)
        if dotted_re is not None:
            text = dotted_re.sub(lambda m: f"{NAMESPACE}.{m[1]}" if "." in m[1] else m[0], text)
        return text

    return rewrite


def packages_block(apps: list[str]) -> str:
    pkgs = list(CORE_PACKAGES) + [f"{NAMESPACE}.{p}" for p in app_packages(apps)]
    lines = [BLOCK_BEGIN, "[tool.setuptools]",
             f"# configs/ ships as worm_env.configs; the apps live under the {NAMESPACE} namespace (README, Packaging)",
             "packages = ["] + [f'  "{p}",' for p in pkgs] + ["]", "", "[tool.setuptools.package-dir]",
                                                              '"worm_env.configs" = "configs"']
    lines += [f'"{NAMESPACE}.{a}" = "{a}"' for a in apps] + [BLOCK_END]
    return "\n".join(lines)


def rewrite_pyproject(text: str, apps: list[str]) -> str:
    start, end = text.index(BLOCK_BEGIN), text.index(BLOCK_END) + len(BLOCK_END)
    return text[:start] + packages_block(apps) + text[end:]


def candidate_files() -> list[Path]:
    out = []
    for path in sorted(REPO.rglob("*")):
        rel = path.relative_to(REPO)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        text_file = path.suffix in TEXT_SUFFIXES or path.name in TEXT_NAMES
        if path.is_file() and text_file and path != Path(__file__).resolve():
            out.append(path)
    return out


def plan() -> dict[Path, str]:
    """New text of every file that changes."""
    apps = present_apps()
    rewrite = _rewriter(apps)
    changes = {}
    for path in candidate_files():
        old = path.read_text(encoding="utf-8")
        new = rewrite(old)
        if path.name == "pyproject.toml":
            new = rewrite_pyproject(new, apps)
        if new != old:
            changes[path] = new
    return changes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="list the files a run would change; exit 1 if any")
    args = ap.parse_args(argv)
    changes = plan()
    for path in changes:
        print(path.relative_to(REPO))
    if args.check:
        return 1 if changes else 0
    for path, text in changes.items():
        path.write_text(text, encoding="utf-8")
    bins = [REPO / ".venv" / "bin", Path(sys.executable).parent]
    ruff = next((shutil.which("ruff", path=str(b)) for b in bins if shutil.which("ruff", path=str(b))), None)
    ruff = ruff or shutil.which("ruff")
    if ruff:  # `worm_pipe.` imports sort after `worm_env`: let isort order them again
        subprocess.run([ruff, "check", "--select", "I", "--fix", "--quiet", "."], cwd=REPO, check=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
