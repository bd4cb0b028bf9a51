"""docs/findings.md's tables are what the code gives, to the digits shown; the command that
writes them (``teleop-net paper --markdown --gravity both --update docs/findings.md``)
rewrites only its generated regions; the paper table states its gravity policy and
``--gravity both`` puts the two policies side by side.

The whole table under both policies is 32 lockstep runs of 20 s: a few seconds on a
2-vCPU machine, run once for the module."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from teleop_net import paper
from teleop_net.cli import main
from teleop_net.model.controllers import GRAVITY, GRAVITY_POLICY, REGISTRY, controller_values, parse_controller

FINDINGS = Path(__file__).resolve().parents[1] / "docs" / "findings.md"


@pytest.fixture(scope="module")
def rows_both():
    return paper.run_paper(gravity="both", workers=0)


def _committed(policy: str) -> list[str]:
    text = FINDINGS.read_text()
    regions = {p: text[a:b] for p, a, b in paper.generated_regions(text)}
    assert policy in regions, f"docs/findings.md has no generated region for gravity {policy}"
    return [ln for ln in regions[policy].splitlines() if ln.strip()]


@pytest.mark.parametrize("policy", ["on", "off"])
def test_committed_findings_tables_are_what_the_code_gives(rows_both, policy):
    want = [ln for ln in paper.markdown_table(
        [r for r in rows_both if r["gravity"] == policy]).splitlines() if ln.strip()]
    have = _committed(policy)
    assert have[0] == want[0], "the table's header line (its gravity policy) differs"
    assert len(have) == len(want), "the committed table has another number of rows"
    for h, w in zip(have, want):
        assert h == w, ("docs/findings.md is stale: run `teleop-net paper --markdown --gravity "
                        f"both --update docs/findings.md`\n committed: {h}\n code gives: {w}")


def test_a_single_policy_gives_the_rows_of_both(rows_both):
    """``--gravity off`` alone and the off rows of ``--gravity both`` are the same runs."""
    sel = {("slow-free", "pd-d"), ("sharp-contact", "wave-tdpa")}
    pick = lambda p: (paper.experiment_name(p), paper.base_controller(p)) in sel  # noqa: E731
    off = paper.run_paper(gravity="off", workers=0, select=pick)
    both = [r for r in rows_both if r["gravity"] == "off" and (r["experiment"], r["controller"]) in sel]
    assert len(off) == len(both) == 2
    for a, b in zip(off, both):
        assert paper.markdown_rows([a])[2] == paper.markdown_rows([b])[2]


def test_both_policies_side_by_side(rows_both):
    pts = paper.paper_points(gravity="both")
    assert len(pts) == 2 * len(paper.paper_points())
    # each experiment and controller twice in a row: on, then off
    for a, b in zip(rows_both[::2], rows_both[1::2]):
        assert (a["experiment"], a["controller"]) == (b["experiment"], b["controller"])
        assert (a["gravity"], b["gravity"]) == ("on", "off")
    md = paper.markdown_table(rows_both)
    assert md.splitlines()[0].startswith("**") and "both gravity policies" in md.splitlines()[0]
    assert "| gravity |" in md.splitlines()[2]
    # the controllers are the spec's, the policy is a column, not part of the name
    assert {r["controller"] for r in rows_both} == {p.controller for p in paper.paper_points()}
    # gravity changes what it should: wave-tdpa without compensation sags (its error grows)
    for exp in ("sharp-free", "sharp-contact"):
        on, off = (next(r for r in rows_both if r["experiment"] == exp and r["controller"] == "wave-tdpa"
                        and r["gravity"] == g)["headline"]["e_ps_rms"] for g in ("on", "off"))
        assert off > on


def test_one_gravity_policy_for_every_controller():
    vals = {name: controller_values(parse_controller(name))["grav_comp"] for name in REGISTRY}
    assert set(vals.values()) == {GRAVITY[GRAVITY_POLICY]}, vals
    # the per-controller override stays
    assert controller_values(parse_controller("wave-tdpa,grav_comp=0"))["grav_comp"] == 0.0
    for policy, want in (("on", "model-based"), ("off", "no compensation")):
        pts = paper.paper_points(gravity=policy)
        assert {paper.point_gravity(p) for p in pts} == {policy}
        rows = [{"experiment": "x", "controller": "y", "gravity": policy,
                 "headline": {k: 0.0 if f != "{:d}" else 0 for k, _, f in paper.COLUMNS}}]
        assert want in paper.markdown_table(rows).splitlines()[0]


def test_update_rewrites_only_the_generated_regions(rows_both, tmp_path):
    text = FINDINGS.read_text()
    spoiled = re.sub(r"\| 0\.\d\d\d \|", "| 9.999 |", text)
    spoiled = spoiled.replace("## The claims", "## The claims (kept)")
    assert spoiled != text
    p = tmp_path / "findings.md"
    p.write_text(spoiled)
    done = paper.update_file(p, rows_both)
    assert done == ["off", "on"]
    assert p.read_text() == text.replace("## The claims", "## The claims (kept)")
    # again: nothing changes (idempotent)
    paper.update_file(p, rows_both)
    assert p.read_text() == text.replace("## The claims", "## The claims (kept)")


def _one_line_exit_2(code, out, err, *needles):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_update_of_a_file_without_regions_is_one_line(tmp_path, capsys):
    p = tmp_path / "notes.md"
    p.write_text("# no tables here\n")
    code = main(["paper", "--markdown", "--duration", "0.02", "--workers", "0", "--update", str(p)])
    out, err = capsys.readouterr()
    _one_line_exit_2(code, out, err, "notes.md", "no generated region for gravity on")
    assert p.read_text() == "# no tables here\n"
    code = main(["paper", "--update", str(tmp_path / "absent.md"), "--workers", "0"])
    out, err = capsys.readouterr()
    _one_line_exit_2(code, out, err, "absent.md", "no such file")


def test_bad_gravity_is_one_line(capsys):
    code = main(["paper", "--gravity", "sideways", "--workers", "0"])
    out, err = capsys.readouterr()
    _one_line_exit_2(code, out, err, "--gravity", "sideways")
