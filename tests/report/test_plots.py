"""The figures (`peduncle.report.plots`): PNG data URIs, the same bytes every time."""

from __future__ import annotations

import base64

from peduncle.report import plots

from .factory import metrics_row


def _models() -> list[dict]:
    return [
        {**metrics_row(name, "all"), "model": name}
        for name in ("miniinception-all-41f", "pfh-svm-all")
    ]


def test_figures_are_deterministic_pngs():
    with plots.pinned_style():
        first = [plots.pr_plot(_models()), plots.cut_plot(_models())]
        again = [plots.pr_plot(_models()), plots.cut_plot(_models())]
    assert first == again
    for uri in first:
        assert uri.startswith("data:image/png;base64,")
        assert base64.b64decode(uri.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_cut_plot_without_estimates():
    models = [{**m, "pose_cut_success_rate": None} for m in _models()]
    assert plots.cut_plot(models) is None
