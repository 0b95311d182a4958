"""The simulator's runs against the outputs it gave before a structural change
(tests/data/golden_runs.npz, written once by tests/support/golden_runs.py): every drive, both
friction laws, fine output, the exact angles fed back, a replaced compensator and a
gradient. On the machine that wrote the file they agree bit for bit (checked when it was
written); the tolerance here, 1e-12 of each signal's scale, admits another CPU's rounding
and nothing a change of behaviour would give."""

import numpy as np
import pytest
from golden_runs import PATH, cases

STORED = np.load(PATH)
CASES = cases()


@pytest.mark.parametrize("name", sorted(CASES))
def test_run_as_stored(name):
    got = CASES[name]()
    keys = sorted(k.split("/", 1)[1] for k in STORED.files if k.startswith(name + "/"))
    assert keys == sorted(got), f"{name}: stored signals {keys}, computed {sorted(got)}"
    for k in keys:
        want, have = STORED[f"{name}/{k}"], got[k]
        assert have.shape == want.shape and have.dtype == want.dtype, (name, k)
        if want.dtype.kind in "biu":
            np.testing.assert_array_equal(have, want, err_msg=f"{name}/{k}")
        else:
            scale = max(float(np.max(np.abs(want))), 1e-300)
            np.testing.assert_allclose(have, want, rtol=0, atol=1e-12 * scale, err_msg=f"{name}/{k}")
