"""Which sensors' failures can make another sensor's readings drift: a coupling derived from the model.

A sensor's failure leaves the shared state estimate without that sensor's samples. Where another sensor's
readings were predicted mostly from them (the AHRS's attitude from the gyro's integrated rates), the
prediction now wanders, and that sensor's drift hypotheses (bias, dead channel, noisy) explain the
wandering: a cascade. Where the two observe unrelated states (an altimeter and a GPS velocity), the other
sensor's drift is its own failure.

:func:`sensor_coupling` says which: sensor ``a`` is *coupled* to sensor ``b`` when the nominal filter without
``a``'s samples predicts one of ``b``'s channels with at least :data:`COUPLING_SIGMA_FACTOR` times the
standard deviation it has with every sensor (the a-priori prediction at ``b``'s sample times, the filter's
covariance flown :data:`HORIZON_S` from ``fdi.initial_sigma`` through the model's ``Ad``, ``Qd`` and every
other sensor's updates at its own rate). With ``decision.drift_explained_by = "coupled"`` only a coupled
sensor's failure explains another's drift (:meth:`fdi_monitor.fdi.pipeline.FdiPipeline._explanation`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

__all__ = ["COUPLING_SIGMA_FACTOR", "HORIZON_S", "prediction_sigma_ratios", "sensor_coupling"]

#: ``a`` is coupled to ``b`` when losing ``a`` widens a prediction of ``b`` by this factor (in sigma)
COUPLING_SIGMA_FACTOR = 2.0
#: how long the covariances are flown before they are compared (every bundled vehicle's converge within
#: a few seconds; a state only the lost sensor observes keeps growing, which counts as coupled anyway)
HORIZON_S = 10.0


def prediction_sigma_ratios(model: VehicleModel, config: FdiConfig) -> list[list[NDArray[np.float64]]]:
    """``ratios[a][b]``: per channel of sensor ``b``, the nominal filter's prediction sigma without sensor
    ``a``'s samples over the one with every sensor's (``ratios[a][a]`` is ones: not compared)."""
    n_sensors = len(model.sensors)
    # configuration 0 has every sensor; configuration 1 + a lacks sensor a: flown side by side
    P = np.broadcast_to(np.diag(np.square(np.asarray(config.initial_sigma, dtype=float))),
                        (n_sensors + 1, model.n_states, model.n_states)).copy()
    Q = config.process_noise_scale * model.Qd
    steps = max(1, round(HORIZON_S * model.spec.base_rate_hz))
    periods = [max(1, round(model.spec.base_rate_hz / s.rate_hz)) for s in model.sensors]
    prior = [np.zeros((n_sensors + 1, s.size)) for s in model.sensors]
    for k in range(1, steps + 1):
        P = model.Ad @ P @ model.Ad.T + Q
        for i, s in enumerate(model.sensors):
            if k % periods[i]:
                continue
            prior[i] = np.einsum("ij,cjk,ik->ci", s.C, P, s.C)
            R = np.diag(np.square(s.sigma) * config.channel_variance_scale(s.name, s.size))
            PCt = P @ s.C.T
            gain = PCt @ np.linalg.inv(s.C @ PCt + R)
            updated = P - gain @ PCt.transpose(0, 2, 1)
            updated[1 + i] = P[1 + i]  # the configuration without this sensor skips its samples
            P = 0.5 * (updated + updated.transpose(0, 2, 1))
    return [[np.ones(b.size) if a == b.index else np.sqrt(prior[b.index][1 + a] / prior[b.index][0])
             for b in model.sensors] for a in range(n_sensors)]


#: the latest couplings computed, by the identity of their model and configuration (each entry keeps both
#: alive, so an id is not reused while it is here): a fleet's pipelines share one model and configuration,
#: and the computation takes a few tenths of a second
_CACHE: dict[tuple[int, int], tuple[VehicleModel, FdiConfig, NDArray[np.bool_]]] = {}
_CACHE_SIZE = 8


def sensor_coupling(model: VehicleModel, config: FdiConfig) -> NDArray[np.bool_]:
    """``coupled[a, b]``: whether sensor ``a``'s failure widens a prediction of sensor ``b``'s readings by
    :data:`COUPLING_SIGMA_FACTOR` or more (the diagonal is False). A read-only array."""
    key = (id(model), id(config))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model and hit[1] is config:
        return hit[2]
    ratios = prediction_sigma_ratios(model, config)
    n = len(model.sensors)
    coupled = np.array([[a != b and bool(np.max(ratios[a][b]) >= COUPLING_SIGMA_FACTOR) for b in range(n)]
                        for a in range(n)])
    coupled.flags.writeable = False
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (model, config, coupled)
    return coupled
