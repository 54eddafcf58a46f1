"""The support matrix (case x implementation), generated from the registry and
the case files, kept in README.md between markers by `emps matrix --update-readme`."""

from __future__ import annotations

import re
from pathlib import Path

from emps_bench import impls
from emps_bench.harness.case.case import list_cases, load_case
from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.paths import read_text_bounded, write_output

BEGIN, END = "<!-- support-matrix:begin -->", "<!-- support-matrix:end -->"


def matrix_markdown(installed: bool = False) -> str:
    """The built-in implementations' matrix (the README's); installed: with the plugins and
    external programs registered here too (`emps matrix`)."""
    names = [n for n, s in impls.REGISTRY.items() if installed or not s.origin]
    lines = ["| case | dim | " + " | ".join(f"`{n}`" for n in names) + " |",
             "|---|---|" + "---|" * len(names)]
    for cname in list_cases():
        case = load_case(cname)
        cells = []
        for n in names:
            spec = impls.REGISTRY[n]
            cells.append("/".join(spec.precisions) if case.dim in spec.dims else "-")
        lines.append(f"| `{cname}` | {case.dim}D | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| implementation | device | threads | folder | what it is |")
    lines.append("|---|---|---|---|---|")
    for n in names:
        s = impls.REGISTRY[n]
        lines.append(f"| `{n}` | {s.device} | {'yes' if s.threads else '1'} | `impls/{s.family}/` | {s.description} |")
    return "\n".join(lines)


# a README is text of a few hundred kB at most; anything larger is not one
README_MAX_BYTES = 4 * 2**20


def update_readme(path: Path) -> bool:
    """Rewrite the block between the markers of a README (read bounded, written atomically,
    never through a link); a file without the markers is bad input."""
    text = read_text_bounded(path, "--update-readme", README_MAX_BYTES)
    if BEGIN not in text or END not in text:
        raise BadInput(f"--update-readme {path}: no {BEGIN} ... {END} block; allowed: a README "
                       "with the support-matrix markers")
    block = f"{BEGIN}\n{matrix_markdown()}\n{END}"
    new = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda m: block, text, flags=re.S)
    if new != text:
        write_output(path, new)
        return True
    return False


def readme_block(path: Path) -> str | None:
    text = read_text_bounded(path, "README", README_MAX_BYTES)
    m = re.search(re.escape(BEGIN) + r"\n(.*?)\n" + re.escape(END), text, flags=re.S)
    return m.group(1) if m else None


def add_parser(sub) -> None:
    p = sub.add_parser("matrix", help="print the support matrix (case x implementation)")
    p.add_argument("--update-readme", metavar="README", default=None)

    def run(args) -> int:
        if args.update_readme:
            changed = update_readme(Path(args.update_readme))
            print(f"{args.update_readme}: {'updated' if changed else 'already up to date'}")
        else:
            print(matrix_markdown(installed=True))
        return 0

    p.set_defaults(func=run)
