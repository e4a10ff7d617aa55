#!/usr/bin/env python3
"""README's results table, generated from docs/RESULTS.md (the summary `rodyn bench` writes).

    scripts/results_table.py            # check: exit 1 if README.md's table is not the generated one
    scripts/results_table.py --write    # rewrite the table between README.md's markers

Rows: the sequences below, in this order, with the ATE of VARIANT (mean ± std over its seeds)
beside the published figures a user compares against. `.ci/run` runs the check.
"""
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "RESULTS.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- results table: scripts/results_table.py -->", "<!-- end of results table -->"

# The variant of docs/RESULTS.md (`suites/dev.toml` at 5 seeds) that is today's default: the
# first frame of 1000 Fit and 250 rendered iterations (docs/DECISIONS.md).
VARIANT = "first-frame-fit-250"

# sequence -> (what it is, RoDyn-SLAM's published figure, the peers a user would pick), SPEC.md
# and the papers' own tables; the synthetic scenes are `rodyn synth` presets, 100 frames at 320x240.
SEQUENCES = {
    "tum_rpy": ("TUM fr1/rpy, frames 0-249 (static, fast rotation)", "2.8 cm (whole sequence)",
                "DVO-SLAM 2.0 cm, ORB-SLAM3 2.2 (whole sequence)"),
    "bonn_crowd": ("BONN crowd, frames 200-319 (people walking)", "12.3 cm (BONN average)",
                   "DynaSLAM 1.6 cm, DDN-SLAM 1.8 (whole sequence)"),
    "tum_composite": ("TUM fr1/rpy with synthetic walkers inserted (`rodyn synth --composite`)", "-", "-"),
    "walking_xyz": ("synthetic walking_xyz", "-", "-"),
    "walking_static": ("synthetic walking_static", "-", "-"),
    "walking_halfsphere": ("synthetic walking_halfsphere", "-", "-"),
    "balloon": ("synthetic balloon", "-", "-"),
    "moving_box": ("synthetic moving_box", "-", "-"),
}


def rows_of(results: str) -> dict:
    """(sequence, variant) -> (n, ATE cell) from the summary's table."""
    out = {}
    for line in results.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 4 and re.fullmatch(r"\d+/\d+", cells[2]):
            out[(cells[0], cells[1])] = (cells[2], cells[3])
    return out


def table(results: str) -> str:
    rows = rows_of(results)
    lines = ["| sequence | rodyn, ATE | RoDyn-SLAM (paper) | peers |", "|---|---|---|---|"]
    for seq, (what, paper, peers) in SEQUENCES.items():
        if (seq, VARIANT) not in rows:
            sys.exit(f"{RESULTS}: no row for {seq} / {VARIANT}")
        n, ate = rows[(seq, VARIANT)]
        seeds = n.split("/")[0]
        lines.append(f"| {what} | {ate} cm ({seeds} seeds) | {paper} | {peers} |")
    return "\n".join(lines)


def main() -> None:
    readme = README.read_text()
    if BEGIN not in readme or END not in readme:
        sys.exit(f"{README}: the markers {BEGIN!r} and {END!r} are missing")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + BEGIN + "\n" + table(RESULTS.read_text()) + "\n" + END + tail
    if "--write" in sys.argv[1:]:
        README.write_text(new)
        print(f"results table written into {README}")
    elif new != readme:
        sys.exit(f"{README}: the results table is not the one docs/RESULTS.md gives; run scripts/results_table.py --write")
    else:
        print("README results table matches docs/RESULTS.md")


if __name__ == "__main__":
    main()
