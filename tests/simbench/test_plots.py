"""Report figures: they draw what they are given."""
import numpy as np
from PIL import Image

from simbench import plots


def test_contour_offset_figure_draws_its_series(tmp_path):
    s = np.linspace(-10, 10, 41)
    off = np.c_[0.3 * s, -0.1 * s]
    p0 = plots.contour_offset_figure(tmp_path / "a.png", s, off, s, off)
    p1 = plots.contour_offset_figure(tmp_path / "b.png", s, off, s, off, seq_stage=s[:10],
                                     seq_offset=off[:10] + 1.0, seq_used_stage=s[:10],
                                     seq_used=off[:10], title="t")
    a = np.asarray(Image.open(p0).convert("RGB"), int)
    b = np.asarray(Image.open(p1).convert("RGB"), int)
    assert a.shape == b.shape and a.shape[0] > 200 and a.shape[1] > 500
    # the sequence's crosses (tab:orange) appear only where they were given
    orange = lambda img: np.sum((np.abs(img - [255, 127, 14]) < 40).all(axis=2))
    assert orange(a) == 0 and orange(b) > 20
