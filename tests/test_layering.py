"""The layer rule that keeps the architecture visible from the folder tree, as one ordered list.

LAYERS lists the layers lowest first, each a set of module prefixes (an entry point pattern in
the top layers). Every module of rig/ belongs to exactly one layer: the one whose prefix names
it most closely (an entry point, `cli.py` or `__main__.py`, always to the commands). A module
imports only its own entry (its package) and the layers below: nothing above, nothing beside.
Every `import` is read from the source, also those inside functions (a lazy import is still an
arrow) and relative ones. docs/architecture.md names the same layers in the same order, each of
its rows under the layer its modules belong to. The module graph has no circle either.
"""

from __future__ import annotations

import ast
import fnmatch
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "rig"
ARCHITECTURE = ROOT / "docs" / "architecture.md"

# (layer, its entries), lowest first. Entries of one layer are peers that do not import each other.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("the package and its errors", ("rig", "rig.errors", "rig.data")),
    ("pure data and codecs", ("rig.protocols", "rig.model")),
    ("numbers and words", ("rig.text", "rig.stats")),
    ("summaries, files, images and declarations",
     ("rig.evaluation", "rig.storage", "rig.health", "rig.imaging", "rig.devices.registry", "rig.progress",
      "rig.costs")),
    ("the simulator", ("rig.sim",)),
    ("the pipeline and its models", ("rig.vision",)),
    ("devices behind small interfaces", ("rig.devices",)),
    ("configuration", ("rig.config",)),
    ("the control socket", ("rig.service",)),
    ("tools above the pipeline and the devices", ("rig.capture", "rig.calib", "rig.learn", "rig.track")),
    ("the wiring point", ("rig.wiring",)),
    ("the benches", ("rig.bench",)),
    ("the daemon", ("rig.daemon",)),
    ("the doctor", ("rig.doctor",)),
    ("the commands", ("rig.cli", "rig.config_cli", "rig.*.cli", "rig.*.__main__")),
    ("the entry point", ("rig.__main__",)),
)
ENTRY_POINTS = ("rig.*.cli", "rig.*.__main__")      # patterns: each module its own peer


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def rig_modules(root: Path) -> dict[str, Path]:
    return {module_name(path, root): path for path in sorted(root.rglob("*.py"))}


def imports_of(path: Path, root: Path, known: set[str]) -> set[str]:
    """The rig modules a file imports: `from package import module` is the module, the rest the
    package or module named."""
    module = module_name(path, root)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                kept = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(kept + ([base] if base else []))
            for alias in node.names:
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base)
    return {name for name in found if name == "rig" or name.startswith("rig.")}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def entry_of(module: str) -> tuple[int, str]:
    """(layer index, entry) of a module: an entry point pattern first, else the longest prefix."""
    for index, (_, entries) in enumerate(LAYERS):
        if any(fnmatch.fnmatchcase(module, p) for p in entries if p in ENTRY_POINTS):
            return index, module
    matches = [(len(e), index, e) for index, (_, entries) in enumerate(LAYERS) for e in entries
               if e not in ENTRY_POINTS and (_under(module, e) if e != "rig" else module == e)]
    if not matches:
        raise LookupError(f"{module} belongs to no layer")
    _, index, entry = max(matches)
    return index, entry


def arrow_breaks_rule(importer: str, imported: str) -> str | None:
    """Why `importer` may not import `imported`, or None where the rule allows it."""
    (low, own), (high, other) = entry_of(importer), entry_of(imported)
    if high < low or other == own or other == "rig":
        return None
    where = "above it" if high > low else "beside it"
    return f"{importer} imports {imported}: {LAYERS[high][0]!r} is {where} ({LAYERS[low][0]!r})"


def import_graph(root: Path = RIG) -> dict[str, set[str]]:
    modules = rig_modules(root)
    return {module: imports_of(path, root, set(modules)) for module, path in modules.items()}


def violations(graph: dict[str, set[str]]) -> list[str]:
    found = (arrow_breaks_rule(module, name) for module, names in graph.items() for name in sorted(names))
    return [v for v in found if v]


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import circle between modules (strongly connected parts of more than one module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:       # Tarjan's algorithm; the graph is a few hundred modules
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph.get(node, ()):
            if nxt not in graph:
                continue
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            part = []
            while True:
                top = stack.pop()
                part.append(top)
                if top == node:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_every_module_of_rig_belongs_to_exactly_one_layer():
    modules = rig_modules(RIG)
    assert len(modules) > 100
    entries = [e for _, layer in LAYERS for e in layer]
    assert len(entries) == len(set(entries)), "an entry listed in two layers"
    layers = {module: entry_of(module)[0] for module in modules}
    assert layers["rig.devices.registry"] < layers["rig.devices.servo"] < layers["rig.config"] < layers["rig.wiring"]
    assert layers["rig.vision.cli"] == layers["rig.cli"] == len(LAYERS) - 2


def test_no_module_imports_above_or_beside_its_layer():
    assert violations(import_graph()) == []


def test_no_import_circle_between_modules():
    assert circles(import_graph()) == []


PLANTED = [   # the arrows a review planted in a copy of rig/ that the old blacklist let through
    ("sim", "from rig.vision.locator import Locator\n"),
    ("vision", "from rig.track.stream import Tracker\n"),
    ("vision", "def f():\n    from rig import wiring\n"),
    ("capture", "from rig.track import sources\n"),
    ("devices", "from ..track.record import McapRecorder\n"),
    ("config", "import rig.daemon.run\n"),
    ("health", "def f():\n    from rig.daemon.notify import Notifier\n"),
    ("model", "from ..sim.render import Simulator\n"),
    ("learn", "from rig.capture.session import SessionRunner\n"),
]


@pytest.mark.parametrize("where, source", PLANTED)
def test_the_rule_fails_on_each_planted_arrow(tmp_path, where, source):
    package = tmp_path / "rig" / where
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    planted = package / "planted.py"
    planted.write_text(source)
    graph = import_graph(RIG)
    module = f"rig.{where}.planted"
    graph[module] = imports_of(planted, tmp_path / "rig", set(graph))
    assert graph[module], f"{source!r} imports nothing the checker sees"
    assert [v for v in violations(graph) if v.startswith(f"{module} imports ")]


def test_a_circle_is_found_even_through_a_lazy_import():
    graph = {"rig.sim.a": {"rig.sim.b"}, "rig.sim.b": {"rig.sim.c"}, "rig.sim.c": {"rig.sim.a"}, "rig.sim.d": set()}
    assert circles(graph) == [["rig.sim.a", "rig.sim.b", "rig.sim.c"]]


def test_the_architecture_page_states_the_same_layers_in_the_same_order():
    text = ARCHITECTURE.read_text()
    headings = re.findall(r"^\| \*\*(.+?)\*\*", text, flags=re.M)
    assert [h.split(" (")[0] for h in headings] == [name for name, _ in LAYERS]


def test_each_row_of_the_architecture_table_sits_under_its_modules_layer():
    layer, placed = None, 0
    names = [name for name, _ in LAYERS]
    modules = rig_modules(RIG)
    for line in ARCHITECTURE.read_text().splitlines():
        heading = re.match(r"^\| \*\*(.+?)\*\*", line)
        if heading:
            layer = names.index(heading.group(1).split(" (")[0])
            continue
        cell = re.match(r"^\| (`rig/[^|]+)\|", line)
        if not cell or layer is None:
            continue
        first = re.match(r"`(rig/[^`]+)`", cell.group(1)).group(1)
        module = first.removesuffix("/").removesuffix(".py").replace("/", ".").replace("*", "")
        module = next(m for m in modules if _under(m, module.rstrip("._"))) if module not in modules else module
        assert entry_of(module)[0] == layer, f"{first} is listed under {names[layer]!r}"
        placed += 1
    assert placed > 20
