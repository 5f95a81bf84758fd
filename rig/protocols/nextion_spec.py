"""The touchscreen GUI spec (nextion/gui.toml) as objects, and what is derived from it.

`GUI` is the spec the driver uses: pages and components with their ids and types, built from
rig/protocols/nextion_gui.py, which is generated from nextion/gui.toml so that an installed package
carries it. From the same spec come the resolver an emulated display uses to decide which names
exist (`GuiSpec.resolver`) and the check that an assignment suits the attribute's type
(`GuiSpec.check_instruction`). Regenerate the module after editing the TOML:

    .venv/bin/python -m rig.protocols.nextion_spec --write
"""

from __future__ import annotations

import argparse
import pprint
import re
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

# The attributes each component type has, with the kind of value they hold.
ATTRIBUTES: dict[str, dict[str, type]] = {
    "page": {"bco": int},
    "text": {"txt": str, "pco": int, "bco": int},
    "number": {"val": int, "pco": int, "bco": int},
    "button": {"txt": str, "pco": int, "bco": int},
    "progress": {"val": int, "pco": int, "bco": int},
}
# System variables the driver may touch.
SYSTEM_VARIABLES = frozenset({"bkcmd", "dp", "dim", "sleep", "thup", "thsp", "sendxy", "baud", "bauds"})

SPEC_TOML = Path(__file__).resolve().parents[2] / "nextion" / "gui.toml"
GENERATED = Path(__file__).with_name("nextion_gui.py")


@dataclass(frozen=True)
class Component:
    page: str
    name: str
    id: int
    type: str
    rect: tuple[int, int, int, int]
    values: dict = field(default_factory=dict)    # the HMI's initial txt / val
    txt_maxl: int | None = None
    command: str | None = None                    # what a release asks the rig to do
    reads: tuple[str, ...] = ()                   # what the driver reads back on that release
    send_release: bool = False
    empty_val: int | None = None                  # a number value that means "nothing entered"
    extra: dict = field(default_factory=dict)     # keyboard, wrap, ...

    @property
    def qualified(self) -> str:
        return f"{self.page}.{self.name}"

    def attr(self, attr: str) -> str:
        if attr not in ATTRIBUTES[self.type]:
            raise KeyError(f"{self.qualified} ({self.type}) has no attribute {attr}")
        return f"{self.qualified}.{attr}"


@dataclass(frozen=True)
class Page:
    name: str
    id: int
    components: tuple[Component, ...]

    def component(self, name: str) -> Component:
        for comp in self.components:
            if comp.name == name:
                return comp
        raise KeyError(f"page {self.name} has no component {name}")

    def by_id(self, component_id: int) -> Component | None:
        return next((c for c in self.components if c.id == component_id), None)


class GuiSpec:
    def __init__(self, doc: dict):
        self.doc = doc
        self.display = doc["display"]
        self.size = (doc["width"], doc["height"])
        self.baudrate = doc["baudrate"]
        self.encoding = doc["encoding"]
        self.pages = tuple(_page(p) for p in doc["page"])
        _check(self)

    @classmethod
    def from_toml(cls, text: str) -> "GuiSpec":
        return cls(tomllib.loads(text))

    def page(self, name: str) -> Page:
        for page in self.pages:
            if page.name == name:
                return page
        raise KeyError(f"the GUI has no page {name}")

    def page_by_id(self, page_id: int) -> Page | None:
        return next((p for p in self.pages if p.id == page_id), None)

    def component(self, qualified: str) -> Component:
        page, _, name = qualified.partition(".")
        return self.page(page).component(name)

    def touched(self, page_id: int, component_id: int) -> Component | None:
        page = self.page_by_id(page_id)
        return page.by_id(component_id) if page else None

    # ---- derived for an emulated display ----------------------------------------------

    def resolver(self, current_page: Callable[[], str | None]) -> Callable[[str], bool]:
        """Whether a name exists on the display built from this spec: a page, a system variable,
        or `page.component.attr` with an attribute of the component's type, on the page shown
        unless the component is global (every component of this GUI is)."""
        def exists(key: str) -> bool:
            parts = key.split(".")
            if len(parts) == 1:
                return key in SYSTEM_VARIABLES or any(p.name == key for p in self.pages)
            if len(parts) != 3:
                return False
            page_name, comp_name, attr = parts
            try:
                comp = self.page(page_name).component(comp_name)
            except KeyError:
                return False
            if self.doc.get("vscope") != "global" and page_name != current_page():
                return False
            return attr in ATTRIBUTES[comp.type]
        return exists

    def check_instruction(self, text: str) -> str | None:
        """Why an assignment does not suit the spec (wrong type, text longer than txt_maxl), or
        None. Other instructions are not checked here."""
        m = re.fullmatch(r'([A-Za-z_]\w*)\.(\w+)\.(\w+)=(.*)', text, re.S)
        if not m:
            return None
        page, name, attr, value = m.groups()
        try:
            comp = self.page(page).component(name)
        except KeyError as exc:
            return str(exc)
        kind = ATTRIBUTES[comp.type].get(attr)
        if kind is None:
            return f"{page}.{name} has no attribute {attr}"
        is_text = value.startswith('"') and value.endswith('"') and len(value) >= 2
        if kind is str and not is_text:
            return f"{page}.{name}.{attr} takes text, got {value}"
        if kind is int and not re.fullmatch(r"-?\d+", value):
            return f"{page}.{name}.{attr} takes a number, got {value}"
        if is_text and comp.txt_maxl is not None:
            shown = value[1:-1].replace('\\"', '"').replace("\\r", "\n")
            if len(shown) > comp.txt_maxl:
                return f"{page}.{name}.{attr}: {len(shown)} characters, txt_maxl is {comp.txt_maxl}"
        return None


def _page(doc: dict) -> Page:
    comps = []
    for c in doc.get("component", []):
        known = {"name", "id", "type", "rect", "txt", "val", "txt_maxl", "command", "reads",
                 "send_release", "empty_val"}
        values = {k: c[k] for k in ("txt", "val") if k in c}
        comps.append(Component(
            page=doc["name"], name=c["name"], id=c["id"], type=c["type"], rect=tuple(c["rect"]),
            values=values, txt_maxl=c.get("txt_maxl"), command=c.get("command"),
            reads=tuple(c.get("reads", ())), send_release=c.get("send_release", False),
            empty_val=c.get("empty_val"), extra={k: v for k, v in c.items() if k not in known}))
    return Page(doc["name"], doc["id"], tuple(comps))


def _check(spec: GuiSpec) -> None:
    """The spec must be buildable: unique ids from 1, known types, buttons that report."""
    ids = [p.id for p in spec.pages]
    if sorted(ids) != list(range(len(ids))):
        raise ValueError(f"page ids must be 0..{len(ids) - 1}, got {ids}")
    for page in spec.pages:
        comp_ids = [c.id for c in page.components]
        if sorted(comp_ids) != list(range(1, len(comp_ids) + 1)):
            raise ValueError(f"page {page.name}: component ids must be 1..{len(comp_ids)}, got {comp_ids}")
        for comp in page.components:
            if comp.type not in ATTRIBUTES or comp.type == "page":
                raise ValueError(f"{comp.qualified}: unknown type {comp.type}")
            if comp.command and not comp.send_release:
                raise ValueError(f"{comp.qualified}: a command button must send its release")
            for name in comp.reads:
                page.component(name)


def generated_source(toml_text: str) -> str:
    doc = tomllib.loads(toml_text)
    GuiSpec(doc)  # refuse to generate from a spec that does not hold together
    return ('"""The touchscreen GUI spec, generated from nextion/gui.toml. Do not edit: edit the TOML and run\n'
            '`.venv/bin/python -m rig.protocols.nextion_spec --write`."""\n\n'
            f"SPEC = {pprint.pformat(doc, sort_dicts=False, width=100)}\n")


EDITOR_TYPES = {"text": "Text", "number": "Number", "button": "Button", "progress": "Progress bar"}


def markdown_tables(spec: GuiSpec) -> str:
    """The component tables of nextion/README.md: what to place in the Nextion Editor, page by page."""
    out = []
    for page in spec.pages:
        out += [f"#### Page {page.id}: `{page.name}`", "",
                "| id | objname | type | x, y, w, h | initial | txt_maxl | other attributes |",
                "|---|---|---|---|---|---|---|"]
        for c in page.components:
            initial = f'txt "{c.values["txt"]}"' if "txt" in c.values else f'val {c.values.get("val", 0)}'
            other = []
            if c.extra.get("keyboard"):
                other.append("key: numeric keyboard (keybdB)")
            if c.extra.get("wrap"):
                other.append("isbr: True")
            if c.send_release:
                other.append("Touch Release Event: tick *Send Component ID*")
            x, y, w, h = c.rect
            out.append(f"| {c.id} | `{c.name}` | {EDITOR_TYPES[c.type]} | {x}, {y}, {w}, {h} | {initial} | "
                       f"{c.txt_maxl or ''} | {'; '.join(other)} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regenerate or check rig/protocols/nextion_gui.py.")
    parser.add_argument("--write", action="store_true", help="write the generated module")
    parser.add_argument("--table", action="store_true", help="print the component tables for nextion/README.md")
    args = parser.parse_args(argv)
    if args.table:
        print(markdown_tables(GuiSpec.from_toml(SPEC_TOML.read_text())))
        return 0
    source = generated_source(SPEC_TOML.read_text())
    if args.write:
        GENERATED.write_text(source)
        return 0
    if GENERATED.read_text() != source:
        print(f"{GENERATED} is out of date with {SPEC_TOML}; run with --write", file=sys.stderr)
        return 1
    return 0


def __getattr__(name: str):
    # GUI is built on first use, so `--write` works before the generated module exists.
    if name == "GUI":
        from rig.protocols.nextion_gui import SPEC
        globals()["GUI"] = GuiSpec(SPEC)
        return globals()["GUI"]
    raise AttributeError(name)

if __name__ == "__main__":
    sys.exit(main())
