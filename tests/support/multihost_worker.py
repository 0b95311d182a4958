"""One process of a multi-process batch_simulate (tests/test_multihost.py; docs/api.md, "Running on a cluster").

    python tests/support/multihost_worker.py PROCESS_ID NUM_PROCESSES COORDINATOR OUT.npz [LOCAL_DEVICES]

Every process runs the same script with the same inputs (a small batch of one-mode
simulations); ``jax.distributed.initialize`` joins them through the coordinator (a
``host:port`` on loopback in the test), CPU collectives go through gloo, and each process
simulates the shards of its own CPU devices. Each process writes the results gathered
onto it to ``OUT.<process id>.npz``.
"""

import os
import sys

pid, nproc, coord, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
ndev = int(sys.argv[5]) if len(sys.argv) > 5 else 1
os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={ndev}"
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_collectives_implementation", "gloo")
if nproc > 1:
    jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid, initialization_timeout=120)

import numpy as np  # noqa: E402

import mrhs_jax as mj  # noqa: E402

assert jax.process_count() == nproc and len(jax.local_devices()) == ndev, (jax.process_count(), jax.local_devices())
p = mj.default_params(n_modes=1)
ref = mj.reference_preset(p, "ring", duration=0.6)  # the antenna steps at 0.5 s
E = np.array([1.0e11, 1.1e11, 1.2e11, 1.3e11, 1.4e11])  # 5 runs: the last chunk is padded
pb = mj.batch_params(p, {"antenna.E": E, "antenna_motor.k_t": np.linspace(8e-4, 1.2e-3, 5)})
res = mj.batch_simulate(pb, ref, friction="smooth", chunk_size=4)
arrays = {k: np.asarray(getattr(res, k)) for k in ("theta_w", "theta_a", "p_t", "h_t", "gamma_c_balance", "status")}
np.savez(out.replace(".npz", f".{pid}.npz"), devices=len(jax.devices()), processes=jax.process_count(), **arrays)
print(f"process {pid}/{nproc}: {len(jax.local_devices())} local of {len(jax.devices())} devices, theta_a[:, -1] = {arrays['theta_a'][:, -1]}")
if nproc > 1:
    jax.distributed.shutdown()
