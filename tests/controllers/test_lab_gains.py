"""The lab scenario flies gains designed from its own spec (no flight: the design alone)."""

from __future__ import annotations

import pytest

from controllers import design_scenario
from scenarios import load_scenario


def test_lab_2drone_gains_equal_the_design_from_its_spec() -> None:
    s = load_scenario("lab_2drone")
    design = design_scenario(s, "lab_2drone").overrides()
    shipped = {key: getattr(s.controller, key.split(".", 1)[1]) for key in design}
    assert shipped == pytest.approx(design, abs=2e-6)
    # Not tum_ardrone's hand gains (the schema's defaults).
    assert (s.controller.kp_xy, s.controller.kd_xy) != (0.5, 0.35)
    # The faults scenario flies the lab's gains (the faults are not designed for).
    faults = load_scenario("lab_2drone_faults")
    assert faults.controller == s.controller
