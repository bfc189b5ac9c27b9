"""The scenes are not solvable by trivial rules (the full 50-frame figure: `peduncle sim-hardness`)."""

import numpy as np

from peduncle.sim.generate import simulate_recording
from peduncle.sim.hardness import green_pixels, trivial_rule_counts


def test_green_rule_on_known_colours():
    rgb = np.array([[[40, 120, 30], [200, 30, 30], [230, 200, 40], [128, 128, 128]]], np.uint8)
    assert green_pixels(rgb).tolist() == [[True, False, False, False]]


def test_trivial_rules_stay_low():
    frames = [f for cv in ("ducati", "mercuno") for f in simulate_recording(777, cv, "giru", 0, 3)]
    result = trivial_rule_counts(frames)
    for name, c in result.items():
        assert c.tp > 0, name  # the rules do find peduncle pixels, just not only those
        assert c.f1 <= 0.35, (name, c)
    assert result["every RoI pixel is peduncle"].recall == 1.0
