"""bench learner's LP cases: the fresh case solves one new LP every step, the cached case fewer."""

from __future__ import annotations

from testbed.benchmarks.learner import _lp_rate


def test_fresh_lp_every_step_and_cached_case_apart() -> None:
    rate, lps = _lp_rate("paper_sim_3uav", "highspy", 40, share=True, fresh=True)
    assert rate > 0 and lps >= 0.95  # Q changes every step: a new LP each step, shared
    _, lps_each = _lp_rate("paper_sim_3uav", "highspy", 20, share=False, fresh=True)
    assert lps_each >= 0.95 * 3  # every agent solves its own
    _, lps_cached = _lp_rate("paper_sim_3uav", "highspy", 100, share=True, fresh=False)
    assert lps_cached < 0.95  # frozen thetas: states met again are answered by the memo
