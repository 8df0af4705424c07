"""The two output forms: the paper's D, and p = [C x; D u] which keeps the mirror symmetry."""

from __future__ import annotations

import numpy as np

from designer.config import default_config_text, parse_config
from designer.model import build_model
from designer.symmetry import network_symmetry_group


def _model(form: str):
    text = default_config_text().replace('output_form = "paper"', f'output_form = "{form}"')
    return build_model(parse_config(text, form))


def test_stacked_output_is_the_same_weights_on_separate_rows():
    paper, stacked = _model("paper"), _model("stacked")
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=paper.n_x), rng.normal(size=paper.n_u)
    p_stacked = stacked.C @ x + stacked.D @ u
    assert p_stacked.shape == (paper.n_mass + paper.n_u,)
    assert np.allclose(p_stacked[: paper.n_mass], 0.1 * x[: paper.n_mass])
    assert np.allclose(p_stacked[paper.n_mass:], 0.01 * u)
    # same total weight as the paper's form, only not summed into the position rows
    assert np.allclose(np.linalg.norm(paper.C @ x) ** 2 + np.linalg.norm(0.01 * u) ** 2,
                       np.linalg.norm(p_stacked) ** 2)


def test_only_the_stacked_form_keeps_the_mirror():
    assert network_symmetry_group(_model("paper")).order == 1
    assert network_symmetry_group(_model("stacked")).order == 2
