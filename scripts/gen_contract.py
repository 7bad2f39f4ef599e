"""Write ``python/branchfilter/_contract.py`` from the Rust core's contract tables.

The filter's parameters (names, kinds, ranges, choices, defaults, docs, command-line help), its
presets, the layer, statistic and timing names and the Table-5 constants are stated once, in
``rust/src/contract.rs`` (and ``filter.rs``, ``synth.rs``), and exported by ``branchfilter._core``.
This script turns them into typed Python, so that ``mypy --strict`` sees ``FilterParams``'s
fields. Rebuild the extension first (``bash scripts/setup.sh reference,test``), then run
``.venv/bin/python scripts/gen_contract.py``; ``tests/test_contract.py`` fails while the file
differs from what this prints (``--check`` does the same here).
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path
from types import ModuleType

TARGET = Path(__file__).resolve().parent.parent / "python" / "branchfilter" / "_contract.py"
COMMAND = ".venv/bin/python scripts/gen_contract.py"

SOURCE = "``rust/src/contract.rs``"
HEADER = f'''"""The filter's runtime contract, generated from the Rust core ({SOURCE}).

Do not edit: rebuild the extension and run ``{COMMAND}``.
``tests/test_contract.py`` fails while this file differs from what ``branchfilter._core``
exports.
"""

from __future__ import annotations

from dataclasses import dataclass
'''


def _str(text: str, indent: int, prefix: int) -> str:
    """``text`` as a double-quoted literal after ``prefix`` columns, within 100 columns.

    As ``ruff format`` would leave it: on the line if it fits there, else alone on a line in
    parentheses, else split into pieces, one a line.
    """
    quoted = _quote(text)
    if prefix + len(quoted) + 1 <= 100:
        return quoted
    width = 100 - (indent + 4) - 3
    pieces = textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False)
    if len(quoted) <= width + 2:
        pieces = [text]
    lines = [_quote(p + " ") for p in pieces[:-1]] + [_quote(pieces[-1])]
    return "(\n" + "".join(" " * (indent + 4) + q + "\n" for q in lines) + " " * indent + ")"


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _value(value: int | str) -> str:
    return _quote(value) if isinstance(value, str) else repr(value)


def _names(names: tuple[str, ...]) -> str:
    return "(\n" + "".join(f"    {_quote(n)},\n" for n in names) + ")"


def load_core() -> ModuleType:
    """``branchfilter._core``, loaded without the package (whose import needs this file)."""
    if "branchfilter._core" in sys.modules:
        return sys.modules["branchfilter._core"]
    package = importlib.util.find_spec("branchfilter")
    if package is None or not package.submodule_search_locations:
        raise SystemExit("branchfilter is not installed: run bash scripts/setup.sh reference,test")
    for folder in package.submodule_search_locations:
        for path in sorted(Path(folder).glob("_core.*")):
            if path.suffix in (".so", ".pyd"):
                loader = importlib.machinery.ExtensionFileLoader("branchfilter._core", str(path))
                spec = importlib.util.spec_from_loader("branchfilter._core", loader)
                assert spec is not None
                core = importlib.util.module_from_spec(spec)
                loader.exec_module(core)
                return core
    raise SystemExit("branchfilter._core is not built: run bash scripts/setup.sh reference,test")


def render() -> str:
    """The text of ``_contract.py`` for the ``branchfilter._core`` that is built now."""
    _core = load_core()

    ranges, choices, help_lines, doc, fields = [], [], [], [], []
    for name, kind, default, bounds, text, help_text in _core.PARAMS:
        if kind == "int":
            ranges.append(f"    {_quote(name)}: {bounds!r},\n")
            doc.append(f"{name} : int, default {default}")
        else:
            options = ", ".join(map(_quote, bounds))
            choices.append(f"    {_quote(name)}: ({options}{',' * (len(bounds) == 1)}),\n")
            doc.append(f"{name} : {{{options}}}, default {_quote(str(default))}")
        doc.extend(textwrap.wrap(text, 96, initial_indent="    ", subsequent_indent="    "))
        key = f"    {_quote(name)}: "
        help_lines.append(f"{key}{_str(help_text, 4, len(key))},\n")
        kind_name = "int" if kind == "int" else "str"
        fields.append(f"    {name}: {kind_name} = {_value(default)}\n")
    presets = "".join(
        f"    {_quote(preset)}: {{"
        + "".join(f"\n        {_quote(k)}: {_value(v)}," for k, v in values.items())
        + ("\n    " if values else "")
        + "},\n"
        for preset, values in _core.PRESETS.items()
    )
    table5 = "".join(f"    ({d!r}, {b!r}),\n" for d, b in _core.TABLE5)
    reported = ", ".join(map(repr, _core.TABLE5_REPORTED))
    doc_text = "\n".join(["Parameters", "----------", *doc])
    text = f'''{HEADER}
#: Allowed ``(low, high)`` of every integer parameter (``docs/filter.md``).
PARAM_RANGES: dict[str, tuple[int, int]] = {{
{"".join(ranges)}}}

#: Accepted values of every string parameter, the default first.
PARAM_CHOICES: dict[str, tuple[str, ...]] = {{
{"".join(choices)}}}

#: Named parameter sets, as the values they set over the defaults: ``"default"`` is the
#: product's (medial clearance, pruned junctions); ``"paper"`` is every value of the paper's
#: Algorithm A1, bit for bit.
PRESETS: dict[str, dict[str, int | str]] = {{
{presets}}}

#: The command line's help of each parameter's option (``N`` is its value).
PARAM_HELP: dict[str, str] = {{
{"".join(help_lines)}}}

#: Names of the entries of :attr:`FilterResult.stats`.
STAT_NAMES = {_names(_core.STAT_NAMES)}

#: The image layers of a :class:`FilterResult`, in pipeline order.
LAYER_NAMES = {_names(_core.LAYER_NAMES)}

#: The layers :meth:`FilterResult.branches` reads; ``layers=["branches", ...]`` asks for them.
BRANCH_LAYERS = {_names(_core.BRANCH_LAYERS)}

#: The entries of :attr:`FilterResult.timings`, the columns of the paper's Table 5.
TIMING_NAMES = {_names(_core.TIMING_NAMES)}

#: ``(foreground share, branches)`` of the rows of the paper's Table 5.
TABLE5 = (
{table5})

#: The foreground shares the paper's Table 5 reports for those rows (pixel counts / 720x1280).
TABLE5_REPORTED = ({reported})

#: The "Parameters" section of :class:`FilterParams`'s docstring.
PARAMETERS_DOC = """\\
{doc_text}
"""


@dataclass(frozen=True, kw_only=True)
class ParamFields:
    """The fields of :class:`branchfilter.FilterParams`, with their defaults."""

{"".join(fields)}'''
    return _format(text)


def _format(text: str) -> str:
    """``text`` as ``ruff format`` leaves it (the checks run it over the package)."""
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--stdin-filename", str(TARGET), "-"],
        input=text,
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="only report whether the file is up to date"
    )
    args = parser.parse_args(argv)
    text = render()
    current = TARGET.read_text(encoding="utf-8") if TARGET.exists() else ""
    if args.check:
        if current != text:
            print(f"{TARGET} is out of date: run {COMMAND}", file=sys.stderr)
            return 1
        return 0
    if current != text:
        TARGET.write_text(text, encoding="utf-8")
        print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
