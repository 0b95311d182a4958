"""Which simulation a caller runs: one option type for the fit's stages, the experiment
design's information and the shaping of moves.

:class:`SimOptions` names the friction law, its smoothing, the solver steps per period, the
encoders' quantisation, whether the closed loop runs (the controllers from the references)
or a log's voltages are replayed, and the closed loop's controller. It is static (hashable:
part of the compiled programs' keys), and :meth:`SimOptions.simulate_kw` gives the keywords
of :func:`mrhs_jax.simulate` it stands for; the caller adds the drive's arrays (a replay's
voltages) and the adjoint.
"""

from __future__ import annotations

import dataclasses

from ._friction import EXACT, SMOOTH

LOOPS = ("closed", "replay")


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """The simulation run (module docstring).

    - `friction`: ``"smooth"`` (gradients everywhere) or ``"exact"`` (stick-slip events);
    - `smoothing`: the smooth law's velocity scales (wheel, antenna), u/s;
    - `substeps`: integration steps per control period (None: the simulator's default);
    - `quantization`: the simulated encoders read whole counts (closed loop); None: with
      the exact law, as the robot does, and not with the smooth one;
    - `loop`: ``"closed"`` (the controllers from the references) or ``"replay"`` (a log's
      voltages drive the plant);
    - `controller`: the closed loop's controller (:class:`mrhs_jax.AbstractController`;
      None: Table II's law, the paper's).

    The fit's default is the smooth law in the closed loop with quantised encoders
    (``SimOptions()``); the design's, the replay with quantisation by the law
    (``SimOptions(loop="replay", quantization=None)``); the shaping's, the paper's loop
    (``SimOptions(friction="exact")``).
    """

    friction: str = SMOOTH
    smoothing: tuple[float, float] = (5.0, 100.0)
    substeps: int | None = None
    quantization: bool | None = True
    loop: str = "closed"
    controller: object = None

    def __post_init__(self):
        if self.friction not in (SMOOTH, EXACT):
            raise ValueError(f"SimOptions(friction={self.friction!r}): 'smooth' or 'exact'")
        if self.loop not in LOOPS:
            raise ValueError(f"SimOptions(loop={self.loop!r}): 'closed' (the controllers run) or 'replay' (a log's voltages)")
        if self.substeps is not None and not (isinstance(self.substeps, int) and self.substeps > 0):
            raise ValueError(f"SimOptions(substeps={self.substeps!r}): a positive whole number of steps per control period, or None")

    def with_(self, **kw) -> "SimOptions":
        return dataclasses.replace(self, **kw)

    @property
    def quantised(self) -> bool:
        """Whether the simulated encoders read whole counts (`quantization`; None: with the exact law)."""
        return self.friction == EXACT if self.quantization is None else bool(self.quantization)

    def finer(self, factor: int = 2) -> "SimOptions":
        """The same simulation with `factor` times the solver steps per control period."""
        from ._simulate import default_substeps

        n = self.substeps or default_substeps(4, friction=self.friction)
        return self.with_(substeps=factor * n)

    def simulate_kw(self) -> dict:
        """The keywords of :func:`mrhs_jax.simulate` for this simulation (the closed loop's
        controller included; a replay's voltages are the caller's)."""
        kw = dict(friction=self.friction, smoothing=self.smoothing, substeps=self.substeps, quantization=self.quantised)
        if self.loop == "closed" and self.controller is not None:
            kw["controller"] = self.controller
        return kw
