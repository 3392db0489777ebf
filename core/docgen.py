"""Generated parts of the documentation (kept in sync by a test).

``python -m meshflight.docgen`` rewrites the block reference between the
markers of ``docs/topology.md``.
"""
from __future__ import annotations

import inspect
import os
import sys

BEGIN = "<!-- BEGIN GENERATED BLOCK REFERENCE (python -m meshflight.docgen) -->"
END = "<!-- END GENERATED BLOCK REFERENCE -->"


def blocks_markdown() -> str:
    """Markdown reference of every registered block type and its parameters."""
    import meshflight.components as c
    try:
        import meshflight.fmus.block  # noqa: F401  (registers FMU documentation if present)
    except ImportError:
        pass
    from meshflight.components.base import REQUIRED
    out = []
    for name in sorted(c.REGISTRY):
        cls = c.REGISTRY[name]
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
        out.append(f"### `{name}`\n\n{doc}\n")
        if cls.parameters:
            out.append("| parameter | default | unit | meaning |\n|---|---|---|---|")
            for p in cls.parameters:
                d = "required" if p.default is REQUIRED else f"`{p.default!r}`"
                unit = "" if p.unit == "1" else p.unit
                out.append(f"| `{p.name}` | {d} | {unit} | {p.doc} |")
            out.append("")
    return "\n".join(out)


def update(path: str) -> bool:
    """Rewrite the generated section of ``path``; return True if it changed."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    new = text[:a] + "\n" + blocks_markdown() + "\n" + text[b:]
    if new != text:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(new)
        return True
    return False


def main(argv: list[str]) -> int:
    """``python -m meshflight.docgen [FILE]``: FILE (default: the checkout's docs/topology.md) updated in place."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    target = argv[0] if argv else os.path.join(here, "docs", "topology.md")
    try:
        with open(target, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as e:
        sys.stderr.write(f"meshflight.docgen: error: {target}: {e.strerror or e} (installed from {here}, not a "
                         "development checkout? give the Markdown file to update)\n")
        return 2
    if BEGIN not in text or END not in text:
        sys.stderr.write(f"meshflight.docgen: error: {target}: no generated-reference markers ({BEGIN})\n")
        return 2
    print(("updated " if update(target) else "up to date: ") + target)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
