"""batch_simulate across two processes (jax.distributed, CPU collectives), equal to one process.

Two processes on this machine, each with one CPU device of its own, join through a
coordinator on 127.0.0.1 (tests/support/multihost_worker.py); a third, alone with two CPU devices
(the same mesh size, so the same chunks), gives the reference. Both processes of the pair
must hold the whole gathered batch, equal to the single process's.
"""

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it

WORKER = Path(__file__).parent / "support" / "multihost_worker.py"
ROOT = Path(__file__).parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_equal_one(tmp_path):
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", "JAX_PLATFORMS": "cpu"}
    coord = f"127.0.0.1:{_free_port()}"
    pair, single = str(tmp_path / "pair.npz"), str(tmp_path / "single.npz")
    procs = [subprocess.Popen([sys.executable, str(WORKER), str(i), "2", coord, pair], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for i in range(2)]
    procs.append(subprocess.Popen([sys.executable, str(WORKER), "0", "1", "-", single, "2"], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True))
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=900)[0])
    finally:
        for p in procs:
            p.kill()
    for p, o in zip(procs, outs):
        assert p.returncode == 0, o[-3000:]
    ref = np.load(single.replace(".npz", ".0.npz"))
    assert int(ref["processes"]) == 1 and int(ref["devices"]) == 2
    assert np.all(ref["status"] == 0) and ref["theta_a"].shape[0] == 5
    assert np.ptp(ref["theta_a"][:, -1]) > 0  # the members differ: a mix-up of rows would show
    for pid in (0, 1):
        got = np.load(pair.replace(".npz", f".{pid}.npz"))
        assert int(got["processes"]) == 2 and int(got["devices"]) == 2
        for k in ("theta_w", "theta_a", "p_t", "h_t", "gamma_c_balance", "status"):
            np.testing.assert_allclose(got[k], ref[k], rtol=1e-12, atol=1e-15, err_msg=f"process {pid}: {k}")
