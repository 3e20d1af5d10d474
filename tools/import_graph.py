"""The repository's import graph, read from the source with ``ast`` (lazy, function-level imports included),
and its figure: docs/figures/import_graph.png, one box a package stage, an arrow an import between stages.

    python tools/import_graph.py [OUT.png]

test/test_architecture.py checks the same graph (no cycle, imports one way, the ROS package needs rclpy).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ca_i2p_core", "msg_tools", "ca_i2p_ros", "ca_i2p")
# a library stage may import stages of its own rank or below (siblings must not form a cycle)
RANK = {
    "config": 0,
    "geometry": 0,
    "units": 0,
    "ops": 1,
    "cloud_io": 1,
    "data": 2,
    "model": 2,
    "matching": 2,
    "appearance": 2,
    "pose": 2,
    "metrics": 2,
    "checkpoint": 2,
    "figures": 2,
    "registrar": 3,
    "site": 3,
    "localization": 4,
    "training": 4,
    "cli": 5,
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}


def _names_a_module(node: ast.AST) -> bool:
    """A dotted string constant that is a repository module (a bare package name is too often a label)."""
    value = node.value if isinstance(node, ast.Constant) else None
    return isinstance(value, str) and "." in value and value in MODULES


def imports(module: str, top_level_only: bool = False) -> set[str]:
    """Every module ``module`` imports (or only those imported at import time), resolved to a module of this
    repository where it is one. A string constant that is the name of a repository module counts as an
    import (dispatch tables for ``importlib.import_module``), so dynamic edges are checked like static ones."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    found = set()
    for node in tree.body if top_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + [base]).strip(".")
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in MODULES else base)
        elif not top_level_only and _names_a_module(node):
            found.add(node.value)  # a module named in a string: importlib.import_module / __import__ edges
    return found


def graph() -> dict[str, set[str]]:
    """module -> the repository modules it imports."""
    return {m: {i for i in imports(m) if i in MODULES and i != m} for m in MODULES}


def stage(module: str) -> str:
    """``ca_i2p_core.model.network`` -> ``model``; the other packages are one stage each."""
    parts = module.split(".")
    if parts[0] != "ca_i2p_core":
        return parts[0]
    return parts[1] if len(parts) > 1 else "ca_i2p_core"


def draw(out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {**{s: r for s, r in RANK.items()}, "msg_tools": 6, "ca_i2p_ros": 7, "ca_i2p": 8}
    by_row: dict[int, list[str]] = {}
    for s, r in rows.items():
        by_row.setdefault(r, []).append(s)
    pos = {s: ((i + 1) / (len(names) + 1), r) for r, names in by_row.items() for i, s in enumerate(names)}
    edges = {(stage(m), stage(t)) for m, ts in graph().items() for t in ts} - {(s, s) for s in rows}
    edges = {(a, b) for a, b in edges if a in pos and b in pos}
    fig, ax = plt.subplots(figsize=(12, 8))
    for a, b in sorted(edges):
        (x0, y0), (x1, y1) = pos[a], pos[b]
        ax.annotate("", (x1, y1 + 0.18), (x0, y0 - 0.18), arrowprops={"arrowstyle": "->", "color": "0.6", "lw": 0.8})
    for s, (x, y) in pos.items():
        color = "tab:blue" if s in RANK else "tab:orange"
        ax.text(
            x,
            y,
            s,
            ha="center",
            va="center",
            fontsize=10,
            color="white",
            bbox={"boxstyle": "round", "fc": color, "ec": "none"},
        )
    ax.set_ylim(8.6, -0.6)
    ax.set_xlim(0, 1)
    ax.axis("off")
    ax.set_title("imports between stages (arrow: A imports B); ca_i2p_core in blue, bottom rows import upper ones")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


if __name__ == "__main__":
    print(draw(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "docs" / "figures" / "import_graph.png"))
