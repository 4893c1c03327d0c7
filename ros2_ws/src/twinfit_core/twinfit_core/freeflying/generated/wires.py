"""Wire puzzles: tubes swept along centre lines, with a ring or a hook threaded tight on them.

*wire-ring*: a closed ring (a torus of tube radius ``r``) on a wire of the same radius ``r``
bent in 3-D (straight stretches joined by circular bends of random planes), one end fixed in a
disc wider than the ring, the other free. *hooks*: an open hook (a circular arc of wire with a
wide gap) and a second hook threaded on it, its plane across the first one's wire, its own gap
narrower than the wire (the first hook cannot slip out through it). In both the threaded part leaves by riding the other part's wire (its centre on the centre
line, its axis along the tangent, carried by rotation-minimizing frames) past the wire's free
end, the hook then out through the gap. *linked*: two linked loops of wire whose gaps are wider
than the other's wire but narrow enough to read as loops
(:func:`~twinfit_core.freeflying.geometry.loops.wire_loops`): a hairpin hooked into a
horseshoe, each one's leg lying in the other's slot; they slide along each other and come apart
together past the horseshoe's tips.

The clearance ``c`` is the ring's hole radius minus the wire's radius: ``a = r + c``. A ring of
core radius ``Rc = a + r`` centred on a centre line whose bends have radii ``rho >= Rc`` keeps
its core circle ``Rc`` from every point of the centre line near it (a curve of curvature at most
``1 / rho`` stays out of the horn torus of radius ``rho`` about its tangent), so the gap is ``c``
all along the ride. The meshes lie within a sagitta of the true tubes: ``Rc (1 - cos(pi / N))``
for the ring's core polygon, ``rho (1 - cos(dtheta / 2))`` for a wire's bends; both are kept under
``|c| / 6`` and added to the hole, and the ring's core vertices are aligned with the wire's
section vertices at the assembled pose, so the measured gap there is ``c`` plus at most a third.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, Design, chain, screw_z, steps, translate

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_SIDES = 8
LINKED_SIDES = 16  # section vertices of the linked loops at least


@dataclass(frozen=True)
class _Piece:
    """A stretch of centre line ``length`` long: straight (``radius`` 0) or a circular bend of
    ``radius`` towards the direction at angle ``phi`` about the tangent (from the first normal)."""

    length: float
    radius: float = 0.0
    phi: float = 0.0


def _axis_angle(axis: FloatArray, angle: float) -> FloatArray:
    """Rotation by ``angle`` about the unit ``axis``."""
    return se3.exp_so3(np.asarray(axis, dtype=float) * angle)


class _Curve:
    """A centre line from straight pieces and bends, with exact rotation-minimizing frames
    (columns tangent, first normal, second normal): a bend turns the frame about its fixed
    binormal. Evaluated past its ends, it continues straight."""

    def __init__(self, pieces: list[_Piece]) -> None:
        self.pieces = pieces
        self.starts = np.r_[0.0, np.cumsum([p.length for p in pieces])]
        self.origins: list[tuple[FloatArray, FloatArray]] = []
        p, R = np.zeros(3), np.eye(3)
        for piece in pieces:
            self.origins.append((p, R))
            p, R = self._carry(piece, p, R, piece.length)
        self.end = (p, R)

    @staticmethod
    def _carry(piece: _Piece, p: FloatArray, R: FloatArray, ds: float) -> tuple[FloatArray, FloatArray]:
        t = R[:, 0]
        if piece.radius <= 0.0:
            return p + ds * t, R
        d = np.cos(piece.phi) * R[:, 1] + np.sin(piece.phi) * R[:, 2]
        theta = ds / piece.radius
        rot = _axis_angle(np.cross(t, d), theta)
        return p + piece.radius * (np.sin(theta) * t + (1.0 - np.cos(theta)) * d), rot @ R

    @property
    def length(self) -> float:
        return float(self.starts[-1])

    def at(self, s: float) -> tuple[FloatArray, FloatArray]:
        """Point and frame at arc length ``s`` (straight before 0 and past the end)."""
        if s <= 0.0:
            p, R = self.origins[0]
            return p + s * R[:, 0], R
        if s >= self.length:
            p, R = self.end
            return p + (s - self.length) * R[:, 0], R
        i = int(np.searchsorted(self.starts, s, side="right")) - 1
        p, R = self.origins[i]
        return self._carry(self.pieces[i], p, R, s - self.starts[i])

    def samples(self, spacing: float, c: float) -> tuple[FloatArray, FloatArray, float]:
        """Arc lengths along the curve: at ``spacing``, on bends also at most :func:`_bend_step`;
        their frames; and the largest sagitta of a bend's chords."""
        out, sagitta = [np.zeros(1)], 0.0
        for piece, s0 in zip(self.pieces, self.starts[:-1], strict=True):
            step = spacing if piece.radius <= 0.0 else min(spacing, _bend_step(piece.radius, c) * piece.radius)
            n = max(1, int(np.ceil(piece.length / step - 1e-9)))
            out.append(s0 + np.linspace(0.0, piece.length, n + 1)[1:])
            if piece.radius > 0.0:
                sagitta = max(sagitta, piece.radius * (1.0 - np.cos(0.5 * piece.length / piece.radius / n)))
        s = np.concatenate(out)
        return s, np.array([self.at(float(v))[1] for v in s]), sagitta


def _tube(points: FloatArray, frames: FloatArray, radii: FloatArray, sides: int, closed: bool,
          phase: float = 0.0) -> tuple[FloatArray, IntArray]:
    """A tube of polygonal sections (``sides`` vertices on the circle of ``radii[k]`` about
    ``points[k]``, at angles ``phase + 2 pi j / sides`` from the frame's first normal towards its
    second), joined section to section; flat end caps unless ``closed`` (the last section then
    joins the first)."""
    K = len(points)
    ang = phase + 2.0 * np.pi * np.arange(sides) / sides
    offs = np.cos(ang)[None, :, None] * frames[:, None, :, 1] + np.sin(ang)[None, :, None] * frames[:, None, :, 2]
    V = points[:, None, :] + np.asarray(radii, dtype=float)[:, None, None] * offs
    V = V.reshape(-1, 3)
    k = np.arange(K if closed else K - 1)[:, None]
    j = np.arange(sides)[None, :]
    a, b = k * sides + j, k * sides + (j + 1) % sides
    c, d = ((k + 1) % K) * sides + (j + 1) % sides, ((k + 1) % K) * sides + j
    F = [np.stack([a, b, c], axis=-1).reshape(-1, 3), np.stack([a, c, d], axis=-1).reshape(-1, 3)]
    if not closed:  # fans about the end points, facing out of the ends
        first, last = len(V), len(V) + 1
        V = np.vstack([V, points[0], points[-1]])
        jj = np.arange(sides)
        F.append(np.stack([np.full(sides, first), (jj + 1) % sides, jj], axis=1))
        F.append(np.stack([np.full(sides, last), (K - 1) * sides + jj, (K - 1) * sides + (jj + 1) % sides], axis=1))
    return V, np.concatenate(F).astype(np.int64)


def _ring(centre: FloatArray, frame: FloatArray, core: float, r: float, core_sides: int, sides: int,
          keep: IntArray | None = None) -> tuple[FloatArray, IntArray]:
    """A torus about ``frame``'s tangent (its axis) through ``centre``: core vertices at angles
    ``2 pi j / core_sides`` from the frame's first normal (a wire's section angles), sections of
    ``sides`` vertices (one pointing into the hole when ``sides`` is a multiple of 4). ``keep``:
    the core indices of an open ring (a hook), in order; None: closed."""
    j = np.arange(core_sides) if keep is None else np.asarray(keep)
    psi = 2.0 * np.pi * j / core_sides
    radial = np.cos(psi)[:, None] * frame[:, 1] + np.sin(psi)[:, None] * frame[:, 2]
    tangent = -np.sin(psi)[:, None] * frame[:, 1] + np.cos(psi)[:, None] * frame[:, 2]
    frames = np.stack([tangent, np.broadcast_to(frame[:, 0], tangent.shape), radial], axis=-1)
    return _tube(centre + core * radial, frames, np.full(len(j), r), sides, keep is None)


def _sides(length: float, spacing: float, at_least: int = MIN_SIDES) -> int:
    """Section vertices: arcs of ``spacing`` along ``length``, a multiple of 4."""
    n = max(at_least, int(np.ceil(length / spacing)))
    return int(4 * np.ceil(n / 4))


def _core_sides(core: float, c: float, spacing: float, wire_sides: int) -> int:
    """Core polygon vertices of a ring of core radius ``core``: arcs of ``spacing``, a sagitta
    of at most ``|c| / 6``, and a multiple of the wire's section vertices (every section vertex
    then faces a core vertex)."""
    accurate = int(np.ceil(np.pi / np.arccos(max(1.0 - abs(c) / (6.0 * core), -1.0))))
    n = max(_sides(2.0 * np.pi * core, spacing), accurate)
    return wire_sides * int(np.ceil(n / wire_sides))


def _bend_step(radius: float, c: float) -> float:
    """Largest angle step of a bend of ``radius`` whose chords' sagitta is at most ``|c| / 6``."""
    return 2.0 * float(np.arccos(max(1.0 - abs(c) / (6.0 * radius), -1.0)))


def _pose(p: FloatArray, R: FloatArray) -> FloatArray:
    return se3.make(R, p)


def wire_ring(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """A ring on a bent wire with an end stop: ride it along the wire and off the free end."""
    r = rng.uniform(0.025, 0.04)
    core_bound = 2.0 * r + 2.0 * abs(c)  # the ring's core radius is less
    n_bends = int(rng.integers(2, 4))
    pieces = [_Piece(rng.uniform(0.2, 0.3))]
    for _ in range(n_bends):
        rho = max(rng.uniform(1.5, 3.0) * 2.0 * r, core_bound)  # bends no sharper than the ring's core
        pieces.append(_Piece(rho * np.radians(rng.uniform(35.0, 75.0)), rho, rng.uniform(0.0, 2.0 * np.pi)))
        pieces.append(_Piece(rng.uniform(0.1, 0.25)))
    curve = _Curve(pieces)
    stop_radius = max(rng.uniform(4.0, 5.0) * r, core_bound + 2.0 * r)  # wider than the ring
    stop = rng.uniform(1.5, 2.5) * r
    s_start = r + rng.uniform(0.5, 1.5) * r

    sides = _sides(2.0 * np.pi * r, spacing)
    N = _core_sides(core_bound, c, spacing, sides)
    rho_min = min(p.radius for p in pieces if p.radius > 0.0)
    s, frames, sagitta = curve.samples(spacing, c)
    deviation = core_bound * (1.0 - np.cos(np.pi / N)) + sagitta
    hole = r + c + deviation
    core = hole + r

    # the wire, led by the stop: a disc of the stop's radius behind the centre line's start
    p0, R0 = curve.at(-stop)
    points = np.vstack([p0, np.zeros(3), np.zeros(3), [curve.at(float(v))[0] for v in s[1:]]])
    wire_frames = np.concatenate([np.repeat(R0[None], 3, axis=0), frames[1:]])
    radii = np.r_[stop_radius, stop_radius, np.full(len(s), r)]
    static = _tube(points, wire_frames, radii, sides, closed=False)

    p_start, R_start = curve.at(s_start)
    moving = _ring(p_start, R_start, core, r, N, sides)
    s_end = curve.length + r + abs(c) + EXIT_MARGIN
    reach = core + r
    n = steps((s_end - s_start) * (1.0 + reach / rho_min), c)
    inv = se3.inverse(_pose(p_start, R_start))
    path = np.stack([_pose(*curve.at(float(v))) @ inv for v in np.linspace(s_start, s_end, n)])
    return Design(static, moving, path, f"ring on a wire with {n_bends} bends and an end stop: ride it off the free end")


def hooks(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """A hook with a narrow gap threaded on one with a wide gap: ride it round to the wide gap
    and off the wire's end, then out through the gap."""
    r = rng.uniform(0.03, 0.045)
    core_bound = 2.0 * r + 2.0 * abs(c)
    big = max(rng.uniform(2.5, 3.5) * 2.0 * r, core_bound)  # the static hook's core radius
    margin = rng.uniform(0.3, 0.8) * r
    sides = _sides(2.0 * np.pi * r, spacing)
    N = _core_sides(core_bound, c, spacing, sides)
    # the wide gap: the threaded hook's section (half-thickness r) passes it with the margin
    half_gap = float(np.arcsin((r + abs(c) + margin) / (big - r)))
    span = 2.0 * np.pi - 2.0 * half_gap
    n_arc = max(1, int(np.ceil(span / min(_bend_step(big, c), spacing / big) - 1e-9)))
    sagitta = big * (1.0 - np.cos(0.5 * span / n_arc))
    theta = half_gap + np.linspace(0.0, span, n_arc + 1)
    e_r = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    e_t = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=1)
    z = np.broadcast_to([0.0, 0.0, 1.0], e_r.shape)
    static = _tube(big * e_r, np.stack([e_t, z, e_r], axis=-1), np.full(len(theta), r), sides, closed=False)

    deviation = core_bound * (1.0 - np.cos(np.pi / N)) + sagitta
    core = r + c + deviation + r
    # the threaded hook at the gap's middle (centre on the wire's core, axis along its tangent
    # +y), then turned about z to where it starts; its narrow gap at a random angle
    narrow = max(1, int(round(rng.uniform(0.6, 1.0) * r * N / (2.0 * np.pi * core))))
    first = int(rng.integers(0, N))
    keep = first + narrow + np.arange(N - narrow + 1)
    frame = np.stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], axis=1)  # axis y, normals z, x
    Vm, Fm = _ring(np.array([big, 0.0, 0.0]), frame, core, r, N, sides, keep=keep % N)
    start = float(rng.uniform(0.5, 1.3) * np.pi)
    turned = se3.make(se3.rot_z(start), np.zeros(3))
    Vm = Vm @ turned[:3, :3].T
    ride = screw_z(np.eye(4), -start, 0.0, big + core + r, c)
    out = translate(ride[-1], np.array([core + 2.0 * r + abs(c) + EXIT_MARGIN, 0.0, 0.0]), c)
    return Design(static, (Vm, Fm), chain(ride, out),
                  "hook threaded on a hook: ride it round to the wide gap, off the wire's end and out")


def _stations(lo: float, hi: float, step: float, through: float) -> FloatArray:
    """Stations from ``lo`` to ``hi`` at most ``step`` apart, one of them at ``through`` (the
    tight contacts' section: vertex faces vertex there)."""
    k = np.arange(-np.ceil((through - lo) / step), np.ceil((hi - through) / step) + 1)
    inner = through + step * k
    inner = inner[(inner - lo > 0.2 * step) & (hi - inner > 0.2 * step)]
    return np.concatenate([[lo], inner, [hi]])


def _frames(t: FloatArray, n1: FloatArray) -> FloatArray:
    """Frames (columns tangent, first normal, their cross product) of rows of tangents and normals."""
    n1 = np.broadcast_to(n1, t.shape)
    return np.stack([t, n1, np.cross(t, n1)], axis=-1)


def _u_turn(centre: FloatArray, e1: FloatArray, e2: FloatArray, half: float, count: int) -> tuple[FloatArray,
                                                                                                  FloatArray]:
    """The interior points of a half circle of radius ``half`` about ``centre`` from ``centre -
    half e1`` to ``centre + half e1`` through ``centre - half e2``, and their frames (first
    normal towards the centre)."""
    b = np.pi + np.pi * np.arange(1, count) / count
    radial = np.cos(b)[:, None] * e1 + np.sin(b)[:, None] * e2
    tangent = -np.sin(b)[:, None] * e1 + np.cos(b)[:, None] * e2
    return centre + half * radial, _frames(tangent, -radial)


def linked(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """A hairpin hooked into a horseshoe: turn it along the horseshoe's slot and off its tips.

    The horseshoe (static) is a hairpin bent round the z axis: two concentric arcs of wire of
    radii ``R -+ h`` in the plane z = 0 from a half-circle turn at angle 0 to two free tips, the
    inner one at ``span``, the outer one a few radii further. The hairpin (moving) lies in the
    half plane at angle ``phi0``: two straight legs along z at radii ``R`` and ``R + 2 h``,
    joined by a half-circle turn below the horseshoe, free tips above it, the outer one higher
    (tips side by side, a slot's width apart, read as a closed ring to the centre line). On the
    radial line at ``phi0``, z = 0, the four wires are ``h = 2 r + c + deviation`` apart centre
    to centre: each leg lies in the other part's slot with a gap of ``c`` on either side, the
    slots ``2 h`` wide centre to centre (a wire passes them; they read as loops). A turn about z
    keeps every gap (the arcs are round about it) until the hairpin's leg leaves the slot past
    the tips, which undoes both links at once; the hairpin sliding along z off its own tips is
    the other way out. The known path turns it and then lifts it clear. The horseshoe's arcs
    are faceted within ``|c| / 6`` (the deviation), the legs are straight, and the sections at
    ``phi0`` and z = 0 put a vertex on each contact's radial line."""
    r = rng.uniform(0.025, 0.04)
    radius = rng.uniform(12.0, 20.0) * r  # the slot's middle
    span = np.radians(rng.uniform(90.0, 160.0))
    # finer sections than the other wires': the centre line's radius, which the loop test is in
    # units of, reads short on coarse polygons of a part this small
    sides = _sides(2.0 * np.pi * r, spacing, at_least=LINKED_SIDES)
    far = radius + 4.0 * r + 2.0 * abs(c)  # beyond the horseshoe's outer surface
    step = min(_bend_step(far, c), spacing / far)
    deviation = far * (1.0 - np.cos(0.5 * step))
    half = 2.0 * r + c + deviation
    lo, hi = (half + 4.0 * r) / radius, span - 10.0 * r / radius  # clear of the turn, inside the tips' loops
    phi0 = lo + rng.uniform(0.0, 0.7) * (hi - lo)
    below, above = rng.uniform(1.5, 3.0) * r, rng.uniform(6.0, 9.0) * r
    lead = rng.uniform(3.0, 5.0) * r  # the outer tips' lead (arc length)
    span_out = span + lead / (radius + half)
    z = np.array([0.0, 0.0, 1.0])

    def radial(a: FloatArray) -> tuple[FloatArray, FloatArray]:
        return (np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1),
                np.stack([-np.sin(a), np.cos(a), np.zeros_like(a)], axis=1))

    (e_in, t_in), (e_out, t_out) = radial(_stations(0.0, span, step, phi0)), radial(_stations(0.0, span_out, step, phi0))
    turns = max(4, int(np.ceil(np.pi * half / spacing)))
    turn, turn_frames = _u_turn(np.array([radius, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                                np.array([0.0, 1.0, 0.0]), half, turns)
    points = np.vstack([((radius - half) * e_in)[::-1], turn, (radius + half) * e_out])
    frames = np.concatenate([_frames(-t_in, e_in)[::-1], turn_frames, _frames(t_out, -e_out)])
    static = _tube(points, frames, np.full(len(points), r), sides, closed=False)

    u = np.array([np.cos(phi0), np.sin(phi0), 0.0])  # radial in the hairpin's plane
    h_in, h_out = _stations(-below, above, spacing, 0.0)[:, None], _stations(-below, above + lead, spacing, 0.0)[:, None]
    turn, turn_frames = _u_turn((radius + half) * u - below * z, u, z, half, turns)
    points = np.vstack([(radius * u + h_in * z)[::-1], turn, (radius + 2.0 * half) * u + h_out * z])
    frames = np.concatenate([_frames(np.broadcast_to(-z, (len(h_in), 3)), u), turn_frames,
                             _frames(np.broadcast_to(z, (len(h_out), 3)), -u)])
    moving = _tube(points, frames, np.full(len(points), r), sides, closed=False)

    # past the tips, the hairpin's plane turned away until the nearest points are the margin
    # apart, then lifted above the horseshoe: the frames' origin is on the turn's axis, so a goal
    # only turned about it would be the straight segment's slerp
    inner = radius - half - r
    past = float(np.arcsin(min(1.0, (r + abs(c) + EXIT_MARGIN) / inner)))
    turn_off = screw_z(np.eye(4), span_out - phi0 + past, 0.0, radius + 2.0 * half + r, c)
    lift = translate(turn_off[-1], (below + half + 2.0 * r + abs(c) + EXIT_MARGIN) * z, c)
    path = chain(turn_off, lift)
    return Design(static, moving, path,
                  "hairpin hooked into a horseshoe of wire: turn it along the horseshoe's slot and off its tips")
