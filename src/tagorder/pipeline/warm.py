"""Warm-up of the worker processes' kernels, run once by the fork server.

:class:`~tagorder.pipeline.executors.Processes` starts its workers from a
``multiprocessing`` fork server that preloads :mod:`tagorder.pipeline._warm_preload`
(``set_forkserver_preload``), whose import calls :func:`warm_up`: one small synthetic tag
placed with the default method, which loads (or, in a fresh clone, compiles) numba's
kernels of the per-tag path once (other methods' kernels load in each worker, on its first
tag, as before). Every worker forked from the server then starts with them in memory,
where a spawned worker imported tagorder and loaded numba's cache itself (~2.5 s of CPU
each on the development machine), and the server does it while the main process is still
scanning the reads file.

Only an optimisation: any failure here is swallowed (a worker then loads what it needs on
its first tag, as a spawned one does; ``tests/test_pipeline.py`` asks a worker whether its
server warmed up). The server is started once per process, by the first
:class:`~tagorder.pipeline.executors.Processes`, and every later worker forks from it: it
keeps the environment (numba's settings, thread variables) of that moment. The server must
stay single-threaded to fork safely, so nothing here starts a thread pool (the kernels
called release the GIL but run on the calling thread).
"""

from __future__ import annotations


def warm_up() -> bool:
    """Place one synthetic tag with ``default`` (see the module docstring); True when it
    ran."""
    try:
        import numpy as np

        from tagorder.localize import Context, get_method
        from tagorder.model import Reads, TagReads
        from tagorder.model.geometry import antenna_positions
        from tagorder.model.survey import Antenna, Poses, Survey

        n = 240
        t = np.linspace(0.0, 12.0, n)
        poses = Poses(time_s=np.array([0.0, 12.0]), x_m=np.array([0.0, 0.6]),
                      y_m=np.zeros(2), z_m=np.full(2, 0.5), heading_rad=np.zeros(2))
        survey = Survey(antennas={1: Antenna(offset_m=np.zeros(3),
                                            boresight=np.array([0.0, 1.0, 0.0]))})
        f_hz = 920.625e6 + 0.25e6 * (np.arange(n) % 8)
        ant = np.ones(n, dtype=np.int32)
        xyz = antenna_positions(poses, survey, t, ant)
        d = np.linalg.norm(xyz - np.array([0.3, 0.9, 0.6]), axis=1)
        phase = np.mod(4 * np.pi * f_hz / 299_792_458.0 * d, 2 * np.pi)
        reads = Reads(time_s=t, epc_index=np.zeros(n, dtype=np.int32), epcs=np.array(["A"]),
                      antenna=ant, frequency_hz=f_hz, phase_rad=phase,
                      rssi_dbm=np.full(n, -55.0)).with_positions(xyz)
        region = np.array([[-0.6, 1.2], [0.6, 1.2], [0.1, 1.1]])
        # a survey size the coherent regime runs at, so its search's kernels load too
        get_method("default")._locate_tag(TagReads("A", reads),
                                          Context(survey, poses, region, n_tags=20))
        return True
    except Exception:  # noqa: BLE001 - an optimisation only (module docstring)
        return False

