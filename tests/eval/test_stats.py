"""Wilson intervals, the bootstrap and the paired bootstrap."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.eval.stats import bootstrap_ci, paired_bootstrap, quantile, ratio, wilson


def test_wilson_known_values_and_edges():
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)
    assert wilson(20, 20)[1] == 1.0 and wilson(0, 0) is None


def test_bootstrap_is_deterministic_and_brackets_the_mean():
    rng = np.random.default_rng(1)
    samples = [(float(x), 1.0) for x in rng.normal(3.0, 1.0, 50)]
    a, b = bootstrap_ci(samples), bootstrap_ci(samples)
    assert a == b and a[0] < ratio(samples) < a[1]
    assert bootstrap_ci([]) is None
    q = quantile(50)
    ci = bootstrap_ci([[1.0, 2.0], [3.0], [10.0, 11.0]], q)
    assert ci[0] <= q([[1.0, 2.0], [3.0], [10.0, 11.0]]) <= ci[1]


def test_paired_bootstrap_pairs_shared_keys():
    keys = [("spoken_qa", s) for s in range(40)]
    a = {k: (float(k[1] % 2), 1.0) for k in keys}
    same = paired_bootstrap(a, dict(a))
    assert same.diff == 0.0 and not same.significant and same.n == 40
    better = {k: (1.0, 1.0) for k in keys}
    d = paired_bootstrap(a, better)
    assert d.diff == pytest.approx(0.5) and d.significant
    # only the shared seeds are compared
    d = paired_bootstrap(a, {("spoken_qa", 0): (1.0, 1.0), ("asr", 99): (0.0, 1.0)})
    assert d.n == 1 and d.diff == 1.0 and not d.significant  # one pair proves nothing
    assert paired_bootstrap(a, {}).n == 0 and not paired_bootstrap(a, {}).significant
