"""Physical simulator of RFID phase surveys: scene -> :class:`~tagorder.model.Bundle`.

>>> from tagorder.sim import simulate, PRESETS
>>> bundle = simulate("library-demo", seed=1)            # doctest: +SKIP
>>> bundle = simulate("mobitagbot-low", seed=2, n_channels=8, pi_ambiguity=True)  # doctest: +SKIP

- :func:`simulate` returns the bundle in memory (write it with ``tagorder.io.write_bundle``);
- :func:`scene_for` returns the :class:`Scene` (every physical parameter) a preset and
  overrides give; :func:`run` simulates a scene and keeps the hidden truth of every read
  (:class:`Simulation`), for tests and benchmarks.

Modules: :mod:`~tagorder.sim.scene` (parameters), :mod:`~tagorder.sim.presets`,
:mod:`~tagorder.sim.layout` (tags), :mod:`~tagorder.sim.motion`,
:mod:`~tagorder.sim.propagation` (multipath), :mod:`~tagorder.sim.inventory` (ALOHA,
hopping), :mod:`~tagorder.sim.engine` (phase, RSSI, bundle).
"""

from __future__ import annotations

from typing import Any

from tagorder.model import Bundle
from tagorder.sim.engine import Simulation, run
from tagorder.sim.presets import PRESETS, preset_builder, scene_for
from tagorder.sim.scene import CHANNEL_PLANS, ENVIRONMENTS, MOTIONS, Scene


def simulate(preset: str, *, seed: int, **overrides: Any) -> Bundle:
    """Simulate a survey of a preset scene.

    Parameters
    ----------
    preset : str
        A key of :data:`PRESETS`.
    seed : int
        Deterministic: the same preset, seed and overrides give the same bundle.
    **overrides
        :class:`Scene` field values (unknown names raise ``TypeError``).

    Returns
    -------
    Bundle
        survey, reads, poses, catalog (shelves and belts) and truth; ``notes`` carry
        diagnostics (read counts, speed drift, multipath phase error).
    """
    return run(scene_for(preset, seed, **overrides)).bundle


__all__ = ["CHANNEL_PLANS", "ENVIRONMENTS", "MOTIONS", "PRESETS", "Scene", "Simulation",
           "preset_builder", "run", "scene_for", "simulate"]
