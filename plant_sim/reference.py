"""References of a plant for the family benchmark: the step-response index I_ar of an SOPDT
model, the best SOPDT approximation a fit of the true step response finds, and the ultimate
period.

    I_ar = int_0^{10 Tar} |y - y_m| dt / (Tar |K|)     (unit steps, Tar = residence_time)

is the index I of plant_sim.quality with the average residence time in place of the lag sum
(defined for plants with leads and dead time alike) and divided by the static gain |K|, so it
compares plants of any gain and time scale.
"""

import math

import numpy as np
import scipy.optimize

from plant_sim.family import residence_time
from plant_sim.model import PlantSpec
from plant_sim.quality import INDEX_POINTS, sampled_step_response, sopdt_index

FIT_POINTS = 4001  # samples of the step response in the least-squares fit
POLISH_POINTS = 20001  # samples of the reference in the direct minimisation of I_ar
FIT_BOUNDS = ((0.5, 0.0, 1e-4, 0.0), (2.0, 10.0, 10.0, 25.0))  # k, theta, b, r (see _model)
FREQ_POINTS = 20001  # log grid of the phase-crossover search
ZOH_MIN_PERIOD_SCANS = 4.0  # shortest period [scans] for which the hold is a delay h/2


def ar_reference(plant: PlantSpec, points: int = INDEX_POINTS):
    """(Tar |K|, 10 Tar, the plant's unit-step response at ``points`` times on [0, 10 Tar]):
    the plant's side of I_ar, for ``ar_index``."""
    tar = residence_time(plant)
    return tar * abs(plant.gain), 10.0 * tar, sampled_step_response(plant, 10.0 * tar, points)


def ar_index(reference, K, theta, a, b) -> float:
    """I_ar of K e^{-theta s} / (a s^2 + b s + 1) against ``ar_reference(plant)``; NaN for a
    missing parameter or a model that is not a stable plant."""
    if None in (K, theta, a, b):
        return math.nan
    return sopdt_index(reference, K, theta, a, b)


def sopdt_step(t: np.ndarray, K: float, theta: float, a: float, b: float) -> np.ndarray:
    """Unit-step response of K e^{-theta s} / (a s^2 + b s + 1) at times t [s] (a >= 0,
    b > 0; over-, critically and underdamped)."""
    tau = np.maximum(np.asarray(t, dtype=float) - theta, 0.0)
    if a <= 0.0:
        return K * -np.expm1(-tau / b)
    sigma = b / (2.0 * a)
    q = sigma * sigma - 1.0 / a  # > 0 overdamped, < 0 underdamped
    if q > 1e-10 * sigma * sigma:
        r = math.sqrt(q)
        p2 = sigma + r
        p1 = 1.0 / (a * p2)  # sigma - r without cancellation
        y = 1.0 - (p2 * np.exp(-p1 * tau) - p1 * np.exp(-p2 * tau)) / (p2 - p1)
    elif q < -1e-10 * sigma * sigma:
        w = math.sqrt(-q)
        y = 1.0 - np.exp(-sigma * tau) * (np.cos(w * tau) + sigma / w * np.sin(w * tau))
    else:
        y = 1.0 - np.exp(-sigma * tau) * (1.0 + sigma * tau)
    return K * y


def _model(p):
    """(k, theta, a, b) from the fit's parameters (k, theta, b, r), a = r b^2: r = 0 is first
    order, 0.25 critically damped, above it underdamped (r <= 25: zeta >= 0.1). In units of
    the plant's gain and Tar."""
    k, theta, b, r = p
    return k, theta, r * b * b, b


def _starts(t, y):
    """Starting points: dead times 0, half and all of the time to 5 % of the response, the
    rest of the residence time as b, and r from first order to underdamped."""
    reached = np.nonzero(np.abs(y) >= 0.05)[0]
    tx = float(t[reached[0]]) if reached.size else 0.0
    out = []
    for theta in (0.0, 0.5 * tx, tx):
        b = max(1.0 - theta, 0.05)
        for r in (0.0, 0.15, 0.25, 1.0):
            out.append((1.0, theta, b, r))
    return out


def best_sopdt(plant: PlantSpec, reference=None) -> dict:
    """The best SOPDT approximation of plant's step response: least squares (scipy,
    several starts) on FIT_POINTS samples over [0, 10 Tar], then a Nelder-Mead polish of I_ar
    itself from the best; returns K, theta [s], a [s^2], b [s] and I (I_ar against
    ``reference``, default ``ar_reference(plant)``) of the one with the smaller I_ar."""
    tar, K = residence_time(plant), plant.gain
    reference = ar_reference(plant) if reference is None else reference
    t = np.linspace(0.0, 10.0, FIT_POINTS)  # in Tar
    y = sampled_step_response(plant, 10.0 * tar, FIT_POINTS) / K

    def residuals(p):
        return sopdt_step(t, *_model(p)) - y

    lo, hi = FIT_BOUNDS
    fits = [scipy.optimize.least_squares(residuals, np.clip(p0, lo, hi), bounds=(lo, hi),
                                         x_scale=(1.0, 0.1, 0.1, 0.1))
            for p0 in _starts(t, y)]
    ls = min(fits, key=lambda f: f.cost).x
    coarse = ar_reference(PlantSpec(tuple(v / K for v in plant.num), plant.den, plant.delay),
                          POLISH_POINTS)
    scale = (1.0, tar, tar * tar, tar)

    def index(p):
        k, theta, a, b = _model(np.clip(p, lo, hi))
        v = sopdt_index(coarse, k, theta * tar, a * tar * tar, b * tar)
        return v if math.isfinite(v) else math.inf

    polished = scipy.optimize.minimize(index, ls, method="Nelder-Mead",
                                       options={"xatol": 1e-7, "fatol": 1e-9,
                                                "maxiter": 4000}).x
    best = None
    for p in (ls, np.clip(polished, lo, hi)):
        k, theta, a, b = (v * s for v, s in zip(_model(p), scale, strict=True))
        i = sopdt_index(reference, k * K, theta, a, b)
        if best is None or i < best["I"]:
            best = {"K": float(k * K), "theta": float(theta), "a": float(a), "b": float(b),
                    "I": float(i)}
    return best


def phase_crossover(plant: PlantSpec, extra_delay: float = 0.0) -> float:
    """The lowest frequency [rad/s] where arg G(jw) = -180 deg (G with ``extra_delay`` [s]
    more dead time); NaN if the phase never gets there (below 1e4 / Tar)."""
    delay = plant.delay + extra_delay
    sign = math.copysign(1.0, plant.gain)  # the loop's sign: arg of G/K

    def phase(w):
        """arg G(jw) + 180 deg, continuous over the increasing frequencies w [rad/s]."""
        s = 1j * np.asarray(w, dtype=float)
        g = sign * np.polyval(plant.num, s) / np.polyval(plant.den, s)
        return np.unwrap(np.angle(g)) - delay * s.imag + math.pi

    w = np.logspace(-4.0, 4.0, FREQ_POINTS) / residence_time(plant)
    ph = phase(w)  # starts just below +180 deg
    below = np.nonzero(ph <= 0.0)[0]
    if below.size == 0:
        return math.nan
    i = below[0]
    offset = ph[i - 1] - phase(w[i - 1 : i])[0]

    def f(x):  # the phase at x, continued from the grid point before the crossing
        return phase(np.array([w[i - 1], x]))[-1] + offset

    return float(scipy.optimize.brentq(f, w[i - 1], w[i], xtol=1e-12 * w[i], rtol=1e-12))


def ultimate_period(plant: PlantSpec, sample_time: float = 0.0,
                    relay_delay: float = 0.0) -> tuple[float, str]:
    """(Tu [s], source): 2 pi / the phase-crossover frequency of the plant ("plant"); for a
    plant whose phase never reaches -180 deg (a second-order lag without dead time), that of
    the plant with the sample-and-hold's delay h/2 ("zoh"), the loop the relay sees. The
    hold is that delay only well below the Nyquist frequency: a crossover of a period below
    ZOH_MIN_PERIOD_SCANS scans is none, the sampled loop cycles on its scans (a lead and no
    dead time, the phase staying above -90 deg), and a relay tuner adds a delay to cycle at
    all. With ``relay_delay`` [s] (autotuner.phases.RELAY_DELAY_SCANS scans) it is then that
    of the loop with that delay too ("relay_delay"), the loop the relay then sees."""
    w = phase_crossover(plant)
    if math.isfinite(w):
        return 2.0 * math.pi / w, "plant"
    if sample_time > 0.0:
        loops = [(0.5 * sample_time, "zoh")]
        if relay_delay > 0.0:
            loops.append((0.5 * sample_time + relay_delay, "relay_delay"))
        for extra, source in loops:
            w = phase_crossover(plant, extra)
            if 2.0 * math.pi / w >= ZOH_MIN_PERIOD_SCANS * sample_time:  # (NaN: False)
                return 2.0 * math.pi / w, source
    return math.nan, "none"
