"""Which built-in plants of a scenario carry an organ, and which folds test only on such
plants: the tables of ``docs/semantic.md`` (issue #35, organ-targeted planning).

    python scripts/organ_table.py                   # print the tables (S1, fruit)
    python scripts/organ_table.py --organ flower    # another organ
    python scripts/organ_table.py --write           # rewrite them in docs/semantic.md

Per plant: the organ's triangles, surface (cm2) and points of P^o (the ground truth at
the scenario's voxel size, labelled as evaluate labels it) with their share of P^o. Per
fold: its test plants, those that carry the organ, and whether all do. About a minute for
S1's ten tomatoes (P^o is sampled at 3 mm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from sslnbv.world.ground_truth import ground_truth_cloud, ground_truth_organs  # noqa: E402
from sslnbv.world.mesh import ORGANS, triangle_areas  # noqa: E402
from sslnbv.world.plants import load_plant  # noqa: E402
from sslnbv.world.scenarios import Scenario, get_scenario  # noqa: E402

DOC = ROOT / "docs" / "semantic.md"
BEGIN, END = "<!-- organ-table: begin -->", "<!-- organ-table: end -->"


def plant_row(plant: str, organ: str, voxel_m: float) -> dict:
    """One plant's count of ``organ``: triangles, surface and P^o points."""
    mesh = load_plant(plant)
    mine = mesh.organ == ORGANS.index(organ)
    gt = ground_truth_cloud(mesh, voxel_m)
    points = int(np.count_nonzero(ground_truth_organs(mesh, gt, voxel_m) == ORGANS.index(organ)))
    area = float(triangle_areas(mesh.vertices, mesh.triangles[mine]).sum())
    return {"plant": plant, "class": mesh.plant_class, "triangles": int(mine.sum()),
            "area_cm2": area * 1e4, "points": points, "share": points / len(gt)}


def tables(scenario: Scenario, organ: str) -> str:
    """The two markdown tables: per plant, then per fold."""
    voxel = scenario.processing.voxel_size_m
    rows = {p: plant_row(p, organ, voxel) for p in scenario.plants}
    lines = [f"| plant | class | {organ} triangles | {organ} surface (cm2) | {organ} points "
             f"of P^o ({voxel * 1e3:g} mm) | share of P^o |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['plant']} | {r['class']} | {r['triangles']} | {r['area_cm2']:.0f} | "
              f"{r['points']} | {r['share']:.1%} |" for r in rows.values()]
    lines += ["", f"| fold | test plants | with {organ} | all carry {organ} |", "|---|---|---|---|"]
    for k in range(1, len(scenario.folds) + 1):
        test = scenario.test_plants(k)
        carry = [p for p in test if rows[p]["points"] > 0]
        lines.append(f"| {k} | {', '.join(test)} | {', '.join(carry) or '-'} | "
                     f"{'yes' if len(carry) == len(test) else 'no'} |")
    return "\n".join(lines) + "\n"


def write_into(doc: Path, text: str) -> None:
    """Replace what stands between the markers of ``doc`` with ``text``."""
    page = doc.read_text()
    head, _, rest = page.partition(BEGIN)
    _, _, tail = rest.partition(END)
    if not tail and END not in rest:
        raise SystemExit(f"{doc} has no {BEGIN} ... {END} block")
    doc.write_text(f"{head}{BEGIN}\n{text}{END}{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="s1")
    ap.add_argument("--organ", default="fruit", choices=ORGANS)
    ap.add_argument("--write", action="store_true", help=f"rewrite the tables in {DOC.name}")
    args = ap.parse_args(argv)
    text = tables(get_scenario(args.scenario), args.organ)
    if args.write:
        write_into(DOC, text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
