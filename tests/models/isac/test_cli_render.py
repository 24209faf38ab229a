"""``isac render``: the planning figure as three panels (or one), the inference figure as one."""

from __future__ import annotations

import shutil

import pytest

from fgraph_models.isac.cli.main import main


def test_planning_is_three_panels_numbered_as_the_schedule_runs(tmp_path, capsys):
    out = tmp_path / "fig3.dot"
    assert main(["render", "--stage", "planning", "--horizon", "3", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    dot = out.read_text()
    for title in ("(a) backward", "(b) forward for u", "(c) forward for k"):
        assert f'label="{title}\\l"' in dot
    # T = 3: 5 T + 1 backward messages, then 6 T + 1 forward steps (messages and decisions)
    n_steps = (5 * 3 + 1) + (6 * 3 + 1)
    assert '"1/#1"' in dot and f'"3/#{n_steps}"' in dot and f'"1/#{n_steps}"' not in dot
    assert '"2/u0" [' in dot and 'label=<u₀<BR/><FONT POINT-SIZE="8" COLOR="#D55E00"><B>19<' in dot


def test_one_panel_forney_tikz_and_the_inference_figure(tmp_path):
    tex = tmp_path / "fig3.tex"
    assert main(["render", "--horizon", "2", "--one-panel", "--style", "forney",
                 "--no-legend", "--out", str(tex)]) == 0
    text = tex.read_text()
    assert text.startswith("% fgraph.render") and "(a) backward" not in text
    assert "legend" not in text and "message of" not in text
    out = tmp_path / "inference.dot"
    assert main(["render", "--stage", "inference", "--out", str(out)]) == 0
    dot = out.read_text()
    assert '"#1" -- "s_prev"' in dot and '"#3" -- "s"' in dot and "@title" not in dot


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' missing")
def test_svg_and_pdf(tmp_path):
    assert main(["render", "--horizon", "1", "--out", str(tmp_path / "p.svg")]) == 0
    assert "<svg" in (tmp_path / "p.svg").read_text()
    assert main(["render", "--stage", "inference", "--out", str(tmp_path / "i.pdf")]) == 0
    assert (tmp_path / "i.pdf").read_bytes()[:4] == b"%PDF"


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["render", "--horizon", "0", "--out", str(tmp_path / "p.svg")]) == 2
    assert capsys.readouterr().err.strip() == "isac render: error: --horizon must be >= 1, got 0"
    assert main(["render", "--out", str(tmp_path / "p.gif")]) == 2
    assert "unknown format 'gif'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
