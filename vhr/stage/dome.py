"""LED dome geometry and the grouping of LEDs into lighting conditions (seed 5.2.1, 5.3.4).

The dome is centred at the origin (the subject's head), Y up, metres. LEDs sit on a
sphere of the given diameter and face the centre. A *condition* (bank) is a set of LEDs
switched on together: the seed's 41 conditions are banks of about 22 of the 931 LEDs of
an 8 m dome. Each condition owns the part of the sphere closer to its LEDs than to any
other condition's (the union of its LEDs' spherical Voronoi cells); that region's solid
angle is what image-based relighting integrates an environment map over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import SphericalVoronoi

from vhr.errors import check


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors on a Fibonacci spiral, Y up; near-uniform for any n."""
    check(n >= 1, "fibonacci_sphere()", "n", ">= 1", n)
    i = np.arange(n) + 0.5
    y = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - y * y, 0.0, 1.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def geodesic_sphere(subdivisions: int) -> np.ndarray:
    """Vertices of an icosphere (12, 42, 162, 642, ... points) as (n, 3) unit vectors."""
    import trimesh

    check(0 <= subdivisions <= 6, "geodesic_sphere()", "subdivisions", "in [0, 6]", subdivisions)
    v = np.asarray(trimesh.creation.icosphere(subdivisions=subdivisions).vertices, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def group_leds(directions: np.ndarray, n_groups: int, seed: int = 0, iterations: int = 20) -> np.ndarray:
    """Balanced spherical k-means: a (N,) bank label per LED, banks of near-equal size.

    Sizes differ by at most one (931 LEDs into 41 banks: 29 of 23 and 12 of 22), so on a
    uniform layout the banks have near-equal solid angle. Each iteration assigns LEDs to
    centres by a linear assignment over centre "slots" (each centre repeated to its
    capacity), then moves each centre to its bank's normalized mean direction.
    """
    d = np.asarray(directions, dtype=np.float64)
    n = len(d)
    check(1 <= n_groups <= n, "group_leds()", "n_groups", f"in [1, {n}] (the number of LEDs)", n_groups)
    if n_groups == n:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    centres = fibonacci_sphere(n_groups)
    # a random rotation so the seed matters and the banks do not align with the LED spiral
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    centres = centres @ q.T
    base, extra = divmod(n, n_groups)
    labels = np.zeros(n, dtype=np.int64)
    for _ in range(iterations):
        cost = -d @ centres.T  # (n, k): negative cosine
        # big banks first: the `extra` centres that are currently most crowded get one more slot
        caps = np.full(n_groups, base)
        nearest = np.argmax(-cost, axis=1)
        crowd = np.bincount(nearest, minlength=n_groups)
        caps[np.argsort(-crowd, kind="stable")[:extra]] += 1
        slots = np.repeat(np.arange(n_groups), caps)
        rows, cols = linear_sum_assignment(cost[:, slots])
        new = np.empty(n, dtype=np.int64)
        new[rows] = slots[cols]
        m = np.zeros((n_groups, 3))
        np.add.at(m, new, d)
        centres = m / np.linalg.norm(m, axis=1, keepdims=True)
        if np.array_equal(new, labels):
            break
        labels = new
    return labels


def farthest_point_subset(directions: np.ndarray, k: int) -> np.ndarray:
    """Indices of k of the given directions spread evenly (greedy farthest-point order).

    Starts from the direction closest to straight up, as a dome's "evenly distributed"
    subsets (seed 5.3.4: 41 of 146 conditions) are chosen.
    """
    d = np.asarray(directions, dtype=np.float64)
    check(1 <= k <= len(d), "farthest_point_subset()", "k", f"in [1, {len(d)}]", k)
    chosen = [int(np.argmax(d[:, 1]))]
    best = d @ d[chosen[0]]
    for _ in range(k - 1):
        nxt = int(np.argmin(best))
        chosen.append(nxt)
        best = np.maximum(best, d @ d[nxt])
    return np.sort(np.asarray(chosen))


@dataclass(frozen=True, eq=False)
class Dome:
    """An LED dome and its lighting conditions.

    Attributes
    ----------
    name: preset or user name.
    diameter: sphere diameter in metres (8.0 for the seed's dome).
    led_positions: (N, 3) LED centres in metres, on the sphere, centred at the origin.
    led_radius: radius in metres of each LED's emitting disk (it faces the centre).
    led_radiance: radiance of a fully-on LED (linear, arbitrary but consistent units).
    banks: C arrays of LED indices; condition i switches ``banks[i]`` on.
    """

    name: str
    diameter: float
    led_positions: np.ndarray
    led_radius: float
    led_radiance: float = 1.0
    banks: tuple[np.ndarray, ...] = field(default=())

    def __post_init__(self) -> None:
        where = f"Dome({self.name!r})"
        p = np.asarray(self.led_positions, dtype=np.float64)
        check(p.ndim == 2 and p.shape[1] == 3 and len(p) >= 1, where, "led_positions", "an (N, 3) array with N >= 1", p.shape)
        check(np.isfinite(p).all(), where, "led_positions", "finite", "NaN/Inf")
        check(self.diameter > 0, where, "diameter", "> 0 metres", self.diameter)
        check(0 < self.led_radius < self.diameter / 4, where, "led_radius", f"in (0, {self.diameter / 4}) metres", self.led_radius)
        check(self.led_radiance > 0 and np.isfinite(self.led_radiance), where, "led_radiance", "> 0", self.led_radiance)
        object.__setattr__(self, "led_positions", p)
        banks = self.banks if len(self.banks) else tuple(np.array([i]) for i in range(len(p)))
        clean = []
        for i, b in enumerate(banks):
            b = np.asarray(b, dtype=np.int64).reshape(-1)
            check(len(b) >= 1, where, f"banks[{i}]", "a non-empty list of LED indices (bank_size >= 1)", len(b))
            check(b.min() >= 0 and b.max() < len(p), where, f"banks[{i}]", f"LED indices in [0, {len(p) - 1}]", (int(b.min()), int(b.max())))
            clean.append(b)
        object.__setattr__(self, "banks", tuple(clean))

    # -- construction -------------------------------------------------------------------
    @classmethod
    def make(cls, name: str, n_leds: int, diameter: float, n_conditions: int | None = None,
             layout: str = "fibonacci", led_radius: float = 0.05, led_radiance: float | None = None,
             seed: int = 0, min_elevation_deg: float = -90.0) -> "Dome":
        """Lay out ``n_leds`` on a sphere and group them into ``n_conditions`` banks.

        layout: "fibonacci" (any count) or "geodesic" (icosphere vertex counts 12, 42, 162, ...).
        min_elevation_deg: LEDs below this elevation are removed (a floor opening); the
        count is kept by laying out more points first.
        led_radiance: radiance of a fully-on LED; default: the dome fully on delivers the
        same irradiance to the centre as a uniform environment of radiance 1
        (``4 pi / (n_leds * led_solid_angle)``), so HDRI and dome renders share a scale.
        """
        where = "Dome.make()"
        check(n_leds >= 1, where, "n_leds", ">= 1", n_leds)
        check(layout in ("fibonacci", "geodesic"), where, "layout", "'fibonacci' or 'geodesic'", layout)
        check(-90.0 <= min_elevation_deg < 90.0, where, "min_elevation_deg", "in [-90, 90)", min_elevation_deg)
        if layout == "geodesic":
            counts = {10 * 4**k + 2: k for k in range(7)}
            check(n_leds in counts, where, "n_leds", f"an icosphere vertex count {sorted(counts)} for layout 'geodesic'", n_leds)
            d = geodesic_sphere(counts[n_leds])
        else:
            frac = (1.0 - np.sin(np.radians(min_elevation_deg))) / 2.0
            total = int(np.ceil(n_leds / max(frac, 1e-9)))
            d = fibonacci_sphere(total)
            d = d[d[:, 1] >= np.sin(np.radians(min_elevation_deg)) - 1e-12][:n_leds]
            while len(d) < n_leds:  # rounding: add points until the count is met
                total += 1
                d = fibonacci_sphere(total)
                d = d[d[:, 1] >= np.sin(np.radians(min_elevation_deg)) - 1e-12][:n_leds]
        n_cond = n_leds if n_conditions is None else n_conditions
        check(1 <= n_cond <= n_leds, where, "n_conditions", f"in [1, {n_leds}]", n_cond)
        labels = group_leds(d, n_cond, seed=seed)
        banks = tuple(np.flatnonzero(labels == k) for k in range(n_cond))
        # order the conditions from the top of the dome down, then by azimuth
        dirs = np.array([d[b].mean(0) for b in banks])
        order = np.lexsort((np.arctan2(dirs[:, 0], dirs[:, 2]), -np.round(dirs[:, 1], 2)))
        banks = tuple(banks[i] for i in order)
        if led_radiance is None:
            led_radiance = 4.0 * np.pi / (n_leds * np.pi * led_radius**2 / (diameter / 2.0) ** 2)
        return cls(name=name, diameter=diameter, led_positions=d * diameter / 2.0,
                   led_radius=led_radius, led_radiance=float(led_radiance), banks=banks)

    def with_conditions(self, condition_ids) -> "Dome":
        """A dome with only the given conditions (e.g. the 41 evenly chosen of 146)."""
        ids = np.asarray(condition_ids, dtype=np.int64).reshape(-1)
        check(len(ids) >= 1 and ids.min() >= 0 and ids.max() < self.n_conditions,
              f"Dome({self.name!r}).with_conditions()", "condition_ids", f"indices in [0, {self.n_conditions - 1}]", ids.tolist()[:5])
        return Dome(name=f"{self.name}[{len(ids)}]", diameter=self.diameter, led_positions=self.led_positions,
                    led_radius=self.led_radius, led_radiance=self.led_radiance,
                    banks=tuple(self.banks[i] for i in ids))

    def even_subset(self, k: int) -> "Dome":
        """The k conditions spread most evenly over the dome (seed 5.3.4: 41 of 146)."""
        return self.with_conditions(farthest_point_subset(self.condition_directions, k))

    def regroup(self, n_conditions: int, seed: int = 0) -> "Dome":
        """The same LEDs grouped into a different number of banks (931 -> one per LED...)."""
        labels = group_leds(self.led_directions, n_conditions, seed=seed)
        banks = tuple(np.flatnonzero(labels == k) for k in range(n_conditions))
        return Dome(name=f"{self.name}/{n_conditions}", diameter=self.diameter, led_positions=self.led_positions,
                    led_radius=self.led_radius, led_radiance=self.led_radiance, banks=banks)

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n_leds(self) -> int:
        return len(self.led_positions)

    @property
    def n_conditions(self) -> int:
        return len(self.banks)

    @property
    def radius(self) -> float:
        return self.diameter / 2.0

    @cached_property
    def led_directions(self) -> np.ndarray:
        """(N, 3) unit vectors from the centre to each LED."""
        return self.led_positions / np.linalg.norm(self.led_positions, axis=1, keepdims=True)

    @property
    def led_normals(self) -> np.ndarray:
        """(N, 3) emitting normals: each LED faces the centre."""
        return -self.led_directions

    @cached_property
    def bank_sizes(self) -> np.ndarray:
        return np.array([len(b) for b in self.banks])

    @cached_property
    def condition_of_led(self) -> np.ndarray:
        """(N,) the condition each LED belongs to, -1 for LEDs in no condition."""
        out = np.full(self.n_leds, -1, dtype=np.int64)
        for i, b in enumerate(self.banks):
            out[b] = i
        return out

    @cached_property
    def active_leds(self) -> np.ndarray:
        """Indices of the LEDs that belong to some condition."""
        return np.flatnonzero(self.condition_of_led >= 0)

    @cached_property
    def condition_directions(self) -> np.ndarray:
        """(C, 3) unit mean direction of each condition's LEDs."""
        m = np.array([self.led_directions[b].mean(0) for b in self.banks])
        return m / np.linalg.norm(m, axis=1, keepdims=True)

    @cached_property
    def led_cell_solid_angles(self) -> np.ndarray:
        """(N,) solid angle (sr) of each active LED's spherical Voronoi cell (0 for inactive)."""
        out = np.zeros(self.n_leds)
        act = self.active_leds
        if len(act) >= 4:
            sv = SphericalVoronoi(self.led_directions[act], radius=1.0, threshold=1e-6)
            out[act] = sv.calculate_areas()
        elif len(act) > 0:
            out[act] = 4.0 * np.pi / len(act)
        return out

    @cached_property
    def condition_solid_angles(self) -> np.ndarray:
        """(C,) solid angle (sr) of each condition's region; they sum to 4 pi."""
        cells = self.led_cell_solid_angles
        return np.array([cells[b].sum() for b in self.banks])

    @property
    def led_solid_angle(self) -> float:
        """Solid angle (sr) an LED's disk subtends from the centre."""
        return float(np.pi * self.led_radius**2 / self.radius**2)

    @cached_property
    def condition_power(self) -> np.ndarray:
        """(C,) radiance x solid angle each condition delivers to the centre when fully on.

        Relighting divides by it: an OLAT image over this is the image under a unit
        radiance-times-solid-angle source in that condition's direction.
        """
        return self.bank_sizes * self.led_solid_angle * self.led_radiance

    def nearest_condition(self, directions: np.ndarray) -> np.ndarray:
        """(M,) the condition whose region contains each of the (M, 3) unit directions."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        act = self.active_leds
        led_d = self.led_directions[act]
        out = np.empty(len(d), dtype=np.int64)
        step = 65536
        for s in range(0, len(d), step):
            out[s:s + step] = act[np.argmax(d[s:s + step] @ led_d.T, axis=1)]
        return self.condition_of_led[out]

    def summary(self) -> dict:
        """A JSON-ready description (for manifests)."""
        return {
            "name": self.name,
            "diameter_m": self.diameter,
            "n_leds": self.n_leds,
            "n_conditions": self.n_conditions,
            "led_radius_m": self.led_radius,
            "led_radiance": self.led_radiance,
            "led_positions": self.led_positions.tolist(),
            "conditions": [
                {"index": i, "leds": b.tolist(), "direction": self.condition_directions[i].tolist(),
                 "solid_angle_sr": float(self.condition_solid_angles[i]),
                 "power": float(self.condition_power[i])}
                for i, b in enumerate(self.banks)
            ],
        }
