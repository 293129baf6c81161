"""Exact tables of faces next to an extraordinary vertex (EV), at any n.

The configuration: a face F with an EV of valence K at its corner 0 and a
regular mesh around it. We build the disk D of ``rings`` rings of faces
around the EV (K sectors of the regular lattice glued along their rays),
refine it once with the scheme's own rules and crop the result back to the
same rings. The cropped fine disk has the structure of D, so one exact
matrix S maps level-l control points to level l + 1 on D, for every l.

A sample x of a face G of D falls in a child G' of G with local coordinate
y = 2x - offset (same denominator n). If G' is regular (its support is a
patch of the regular lattice) its row is a row of the regular table, mapped
to D's vertices by unfolding the lattice around G'; the row over the level-0
control points is that row times S^l. If G' is F itself (the EV corner) and
y = 0, the row is the limit mask: the left eigenvector of S for eigenvalue 1.
Otherwise we recurse; samples leave the EV after about log2 n steps and
faces that see the EV but not at a corner get regular within a few steps.
Derivatives follow by the chain rule through the child maps.

Sectors (:class:`SectorKind`): the same machinery around a vertex with
infinitely sharp features. The two sides of an infinitely sharp crease are
independent (the crease rule uses only crease neighbours; smooth edge and
face points lie on one side), so a sharp vertex's neighbourhood splits into
sectors: a dart (a full disk of K faces, one sharp ray), a crease sector (k
faces glued linearly between two sharp rays, the crease rule at the centre)
and a corner sector (the same with the corner rule). Their disks are refined
with the sharp rays as features (boundary edges of the sector disk, which
are infinitely sharp anyway) and the centre's corner sharpness; the outer cut
is a boundary there too, but the crop keeps only vertices whose rules lie
inside. Faces of the recursion along a sharp ray, away from the centre, are
regular boundary faces: their support beyond the ray is made of phantom
points (the scheme's ``PHANTOM_STENCILS``), substituted exactly into the
regular rows.

Butterfly and Kobbelt's scheme have boundary rules of their own and no
phantom points: their boundary sectors (kind CREASE, refined with their own
rules, no features) are tabulated by
:mod:`subdiv_jax.exact.interpolatory_boundary`, which uses these disks.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field as dataclass_field
from fractions import Fraction
from functools import lru_cache
from typing import Union

import flint

from subdiv_jax.exact._rationals import coprime_fraction, fraction
from subdiv_jax.exact.fields import FieldElement, field_nullspace
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import edge_point_of, face_point_index, refine, refine_part
from subdiv_jax.rules.parameterisation import Jacobian, Lattice
from subdiv_jax.rules.sharpness import INFINITELY_SHARP, NO_FEATURES, SharpFeatures
from subdiv_jax.rules.surfaces import SHARP_SCHEMES, SchemeLike, SurfaceScheme, surface_scheme

__all__ = ["EVDisk", "SectorKind", "canonical_coordinate", "ev_disk", "ev_face_rows"]

Exact = Union[Fraction, FieldElement]
Row = dict[int, Exact]
Coordinate = tuple[int, int, int]  # (sector, i, j)


class SectorKind(enum.Enum):
    """The configuration around a centre vertex (boundaries.md, section 4).

    SMOOTH: a full disk of K faces, the smooth rule (an EV, or a regular vertex). K = 2 quads: its
        subdivision matrix has eigenvalues 1, 1/4, 1/4, -1/4, 1/8, ... (the ring, Fourier-split into
        the parts symmetric and antisymmetric under the swap of the two faces): the limit exists (mask
        2/7 at the centre, 2/7 at both edge neighbours, 1/14 at both opposite corners) and the faces'
        samples are tabulated like any EV's, but three eigenvalues of modulus 1/4 leave no tangent plane
        at the centre in general (its derivatives are undefined, as at every EV). K = 2 triangles (Loop's
        pillow: the two faces share both edges at the centre, and the edge between its two neighbours is
        two parallel edges, one per sector, so the disk names its edges by sector, ``face_edges``): S on
        the centre and its two neighbours has eigenvalues 1, 1/8 (their difference), 1/64, and with
        beta(2) = 39/128 the limit mask is 8/21 at the centre and 13/42 at each neighbour.
    DART: a full disk of K faces with one infinitely sharp ray (ray 0); the smooth rule at the centre.
    CREASE: k >= 1 faces between two sharp rays (a boundary or one side of a crease); the crease rule
        (Butterfly, Kobbelt: a boundary vertex, with their boundary rules).
    CORNER: k >= 1 faces between two sharp rays with the corner rule (the centre is interpolated).
    CORNER_DISK: a full disk of K faces without sharp edges whose centre is an infinitely sharp vertex.
    CORNER_DART: a full disk of K faces with one sharp ray whose centre is an infinitely sharp vertex.
    """

    SMOOTH = "smooth"
    DART = "dart"
    CREASE = "crease"
    CORNER = "corner"
    CORNER_DISK = "corner-disk"
    CORNER_DART = "corner-dart"

    @property
    def closed(self) -> bool:
        """Whether the sectors go all the way round (smooth, dart) or lie between two rays."""
        return self not in (SectorKind.CREASE, SectorKind.CORNER)

    @property
    def rays(self) -> int:
        """How many sharp rays the configuration has (0, 1 or 2)."""
        return {SectorKind.DART: 1, SectorKind.CORNER_DART: 1, SectorKind.CREASE: 2, SectorKind.CORNER: 2}.get(self, 0)

    @property
    def corner(self) -> bool:
        """Whether the centre has the corner rule."""
        return self in (SectorKind.CORNER, SectorKind.CORNER_DISK, SectorKind.CORNER_DART)

    def smallest(self, triangular: bool = False, parallel_edges: bool = True) -> int:
        """The fewest faces the configuration takes (quads, or triangles with ``triangular``).

        A sector between two rays takes 1 face, a full disk 2 (glued along the two edges at the centre).
        Two triangles then also share the third edge's ends, as two parallel edges (a pillow), which only
        the refinement with OpenSubdiv's rules keeps apart (``parallel_edges``; the schemes with
        ``sharp_features``): else a disk takes 3 triangles.
        """
        if not self.closed:
            return 1
        return 3 if triangular and not parallel_edges else 2


def canonical_coordinate(k: int, s: int, i: int, j: int, closed: bool = True) -> Coordinate:
    """One name per disk vertex: the centre is (0, 0, 0); the ray between sectors s-1 and s is (s, i, 0).

    ``closed=False`` (crease and corner sectors): sectors 0 .. k-1 lie between ray 0 and ray k, which
    are not glued (sector indices are not taken mod k).
    """
    if i == 0 and j == 0:
        return (0, 0, 0)
    if i == 0:
        return ((s + 1) % k if closed else s + 1, j, 0)
    return (s % k if closed else s, i, j)


def _sector_faces(lattice: Lattice, rings: int) -> list[tuple[tuple[int, int], ...]]:
    """Faces of one sector as lattice points (i, j), counter-clockwise, within the rings."""
    faces = []
    for i in range(rings):
        for j in range(rings):
            if not lattice.triangular:
                faces.append(((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)))
            else:
                if i + j + 1 <= rings:
                    faces.append(((i, j), (i + 1, j), (i, j + 1)))
                if i + j + 2 <= rings:
                    faces.append(((i + 1, j), (i + 1, j + 1), (i, j + 1)))
    return faces


@dataclass(frozen=True, eq=False)
class EVDisk:
    """The disk around an EV, its one-level map S, and its limit mask.

    Attributes:
        scheme, valence, rings: the configuration.
        mesh: the disk's connectivity; vertex 0 is the EV.
        coordinates: ``coordinates[v] = (sector, i, j)``.
        step: ``step[v]`` = row of S: level-(l+1) vertex v from level-l vertices.
        vertex_point, edge_point, face_point: the disk vertex (at the next level) that a
            vertex, an edge (index into ``mesh.edges``) or a face (frozenset) becomes; absent if it leaves
            the disk.
        corner_face: the face (EV, a_0, ...) whose corner 0 is the EV, as a vertex tuple.
        limit: the limit mask at the EV (row over disk vertices).
        index: ``index[coordinate]`` = the disk vertex there (read only).
        kind: the sector kind (``valence`` is then its number of faces).
        sharp_edges: the disk's infinitely sharp edges ``(min, max)``: its sharp rays.
    """

    scheme: SurfaceScheme
    valence: int
    rings: int
    mesh: PolygonMesh
    coordinates: tuple[Coordinate, ...]
    step: tuple[Row, ...]
    vertex_point: dict
    edge_point: dict
    face_point: dict
    corner_face: tuple[int, ...]
    limit: Row
    index: dict[Coordinate, int]
    kind: SectorKind = SectorKind.SMOOTH
    sharp_edges: frozenset = dataclass_field(default_factory=frozenset)

    def coordinate(self, s: int, i: int, j: int) -> Coordinate:
        """:func:`canonical_coordinate` of this disk."""
        return canonical_coordinate(self.valence, s, i, j, self.kind.closed)


def _disk_connectivity(lattice: Lattice, k: int, rings: int, closed: bool = True) -> tuple[list[Coordinate], list[tuple[int, ...]], list[tuple[tuple[int, int, int], ...]]]:
    index: dict[Coordinate, int] = {(0, 0, 0): 0}
    coordinates: list[Coordinate] = [(0, 0, 0)]
    faces, face_coordinates = [], []
    for s in range(k):
        for face in _sector_faces(lattice, rings):
            ids = []
            for i, j in face:
                c = canonical_coordinate(k, s, i, j, closed)
                if c not in index:
                    index[c] = len(coordinates)
                    coordinates.append(c)
                ids.append(index[c])
            faces.append(tuple(ids))
            face_coordinates.append(tuple((s, i, j) for i, j in face))
    return coordinates, faces, face_coordinates


def ev_disk(scheme: SchemeLike, valence: int, rings: int | None = None, kind: SectorKind = SectorKind.SMOOTH) -> EVDisk:
    """The EV disk of a scheme for valence K, or a sector of ``kind``, built and refined once.

    Full disks (smooth, dart, with or without a corner at the centre) need K >= 2 faces (3 triangles for
    the schemes without OpenSubdiv's rules), crease and corner sectors k >= 1
    (:meth:`SectorKind.smallest`); sectors exist for the
    schemes with OpenSubdiv's sharp rules and phantom points (Catmull-Clark, Loop, Loop-Warren, bilinear),
    and crease sectors also for the interpolatory schemes, as their boundary sectors (k faces between two
    boundary edges, the scheme's own boundary rules).
    """
    return _ev_disk(surface_scheme(scheme), valence, rings, SectorKind(kind))




def _sector_features(kind: SectorKind, valence: int, index: dict[Coordinate, int], rings: int, closed: bool):
    """The sharp rays' edges of a sector disk and its features for refinement."""
    rays = ((), (0,), (0, valence))[kind.rays]
    sharp = set()
    for r in rays:
        along = [0] + [index[(r, i, 0)] for i in range(1, rings + 1)]
        sharp |= {(min(a, b), max(a, b)) for a, b in zip(along, along[1:])}
    vertices = {0: INFINITELY_SHARP} if kind.corner else {}
    return frozenset(sharp), SharpFeatures({e: INFINITELY_SHARP for e in sharp}, vertices)


@lru_cache(maxsize=64, typed=True)  # typed: a valence True is refused, not the disk of valence 1
def _ev_disk(scheme: SurfaceScheme, valence: int, rings: int | None, kind: SectorKind = SectorKind.SMOOTH) -> EVDisk:
    fewest = kind.smallest(scheme.lattice.triangular, scheme.sharp_features)
    if not isinstance(valence, int) or isinstance(valence, bool) or valence < fewest:
        raise ValueError(f"valence must be an integer >= {fewest} for a {kind.value} configuration of "
                         f"{scheme.name!r}, got {valence!r}")
    if kind is not SectorKind.SMOOTH and not scheme.sharp_features and not (scheme.boundary_rules and kind is SectorKind.CREASE):
        raise ValueError(f"scheme {scheme.name!r} has no rules for sharp features ({kind.value} sectors exist for "
                         f"{', '.join(SHARP_SCHEMES)}; boundary sectors, kind crease, for the interpolatory schemes too)")
    lattice = scheme.lattice
    closed = kind.closed
    rings = rings or scheme.disk_rings
    coordinates, faces, face_coordinates = _disk_connectivity(lattice, valence, rings, closed)
    index = {c: v for v, c in enumerate(coordinates)}
    sides = _disk_face_edges(valence, face_coordinates, closed)
    if sides is None:
        mesh = PolygonMesh.from_faces(faces, len(coordinates))
    else:  # parallel edges (a disk of two triangles): each face side names its edge
        mesh = PolygonMesh.from_faces(faces, len(coordinates), manifold=False, face_edges=sides)
    fine_name = _fine_names(mesh, lattice, valence, coordinates, face_coordinates, closed)
    as_disk = {fine_vertex: index[name] for fine_vertex, name in fine_name.items() if name in index}
    sharp_edges, features = _sector_features(kind, valence, index, rings, closed)
    if kind is SectorKind.SMOOTH:
        # Only the fine vertices that the crop keeps need rows (about a quarter of them).
        fine = refine_part(mesh, scheme, as_disk)
    else:
        # A sector's rays are boundary edges of its disk: refined as a mesh (the crop drops the
        # vertices whose rules see the outer cut as a boundary), with the rays and the corner as features.
        fine = refine(mesh, scheme, features=features if scheme.sharp_features else NO_FEATURES)
    step: list[Row] = [dict() for _ in coordinates]
    for fine_vertex, v in as_disk.items():
        row = fine.rows[fine_vertex]
        if row is None:
            raise ValueError(f"internal: disk of {rings} rings too small for {scheme.name!r} (vertex {coordinates[v]})")
        step[v] = row
    vertex_point = {v: as_disk[v] for v in range(len(coordinates)) if v in as_disk}
    edge_point = {e: as_disk[p] for e in range(len(mesh.edges)) if (p := edge_point_of(mesh, e)) in as_disk}
    face_point = {}
    if not lattice.triangular:
        for f, face in enumerate(faces):
            if fine.face_point(f) in as_disk:
                face_point[frozenset(face)] = as_disk[fine.face_point(f)]
    corner = next(face for face in faces if face[0] == 0 and coordinates[face[1]] == (0, 1, 0))
    limit = _limit_mask(step, mesh, lattice)
    return EVDisk(scheme, valence, rings, mesh, tuple(coordinates), tuple(step), vertex_point, edge_point, face_point, corner, limit,
                  index, kind, sharp_edges)


def _disk_face_edges(valence: int, face_coordinates, closed: bool) -> list[tuple[int, ...]] | None:
    """Each disk face's side edges where naming edges by their two ends would join distinct edges, else None.

    An edge along a ray is shared by the sectors on both sides of it; any other lies inside one sector
    and is named there. Only a disk of two triangles needs this: in each sector the edge between the
    two ring-1 vertices, the same two ends, one edge per sector.
    """
    names: dict = {}
    sides = []
    for corners in face_coordinates:
        ids = []
        for c, (s, i1, j1) in enumerate(corners):
            _, i2, j2 = corners[(c + 1) % len(corners)]
            ends = frozenset((canonical_coordinate(valence, s, i1, j1, closed),
                              canonical_coordinate(valence, s, i2, j2, closed)))
            on_ray = (j1 == 0 and j2 == 0) or (i1 == 0 and i2 == 0)
            ids.append(names.setdefault(ends if on_ray else (s, ends), len(names)))
        sides.append(tuple(ids))
    pairs = {key if isinstance(key, frozenset) else key[1] for key in names}
    return None if len(pairs) == len(names) else sides


def _fine_names(mesh: PolygonMesh, lattice: Lattice, valence: int, coordinates, face_coordinates,
                closed: bool = True) -> dict[int, Coordinate]:
    """Every fine vertex of the refined disk, named by its disk coordinate at the finer level (doubling)."""
    fine_name: dict[int, Coordinate] = {}
    for v, (s, i, j) in enumerate(coordinates):
        fine_name[v] = canonical_coordinate(valence, s, 2 * i, 2 * j, closed)
    for f, corners in enumerate(face_coordinates):
        s = corners[0][0]
        points = [(i, j) for _, i, j in corners]
        for c in range(len(points)):
            (i1, j1), (i2, j2) = points[c], points[(c + 1) % len(points)]
            fine_name[edge_point_of(mesh, mesh.face_edges[f][c])] = canonical_coordinate(valence, s, i1 + i2, j1 + j2, closed)
        if not lattice.triangular:
            i, j = points[0]
            fine_name[face_point_index(mesh, f)] = canonical_coordinate(valence, s, 2 * i + 1, 2 * j + 1, closed)
    return fine_name


def _children(disk: EVDisk, face: tuple[int, ...], lattice: Lattice) -> list[tuple[int, ...] | None]:
    """The child faces of a disk face in split order, for this rotation; None where a child leaves the disk."""
    # Edge points by the face's own sides: two sides elsewhere may join the same two vertices.
    sides = disk.mesh.side_edges(disk.mesh.face_of(face))

    def edge_point(a, b):
        return disk.edge_point.get(sides[(a, b)])

    centre = None if lattice.triangular else disk.face_point.get(frozenset(face))
    kids = lattice.child_faces(face, disk.vertex_point.get, edge_point, centre)
    return [None if any(v is None for v in kid) else kid for kid in kids]


def _limit_mask(step: list[Row], mesh: PolygonMesh, lattice: Lattice) -> Row:
    """Left eigenvector l of S for eigenvalue 1 on the smallest closed neighbourhood of the EV, sum 1."""
    closed = {0}
    while True:  # grow until S maps the set into itself
        grown = closed | {u for v in closed for u in step[v]}
        if grown == closed:
            break
        closed = grown
    members = sorted(closed)
    position = {v: i for i, v in enumerate(members)}
    size = len(members)
    # l (S - I) = 0  <=>  (S - I)^T l^T = 0
    transposed = [[Fraction(0)] * size for _ in range(size)]
    for v in members:
        for u, w in step[v].items():
            transposed[position[u]][position[v]] += w
    for i in range(size):
        transposed[i][i] -= 1
    basis = field_nullspace(transposed)
    if len(basis) != 1:
        raise ValueError(f"the local subdivision matrix has {len(basis)} eigenvectors for eigenvalue 1; expected one")
    vector = basis[0]
    total = sum(vector, Fraction(0))
    return {v: _simplify(x / total) for v, x in zip(members, vector) if x != 0}


def _simplify(x: Exact) -> Exact:
    if isinstance(x, FieldElement) and x.is_rational():
        return x.as_fraction()
    return x


# ---------------------------------------------------------------- regularity


@dataclass(frozen=True)
class _Unfolded:
    """A regular face's support on the disk: ``columns[k]`` is the disk vertex of support point k, or, with
    phantom points (``combination`` not None), the support's rows are ``combination`` (support x columns)
    over the disk vertices ``columns``."""

    columns: tuple[int, ...]
    combination: object = None


def _unfold(disk: EVDisk, face: tuple[int, ...], support: tuple[tuple[int, int], ...], lattice: Lattice) -> _Unfolded | None:
    """The regular table's support points on the disk, or None if the face is not regular.

    The walk unfolds the lattice from the face across its smooth edges; it stops at sharp edges (the
    sides of an infinitely sharp crease are independent), and support points beyond them are the
    scheme's phantom points. In a sector disk the centre is never part of a regular support (its rule
    is a dart's, a crease's or a corner's), so faces that see it recurse towards it.
    """
    mesh = disk.mesh
    base = lattice.unit_face
    wanted = set(support)
    position: dict[int, tuple[int, int]] = dict(zip(face, base))
    vertex_at: dict[tuple[int, int], int] = {p: v for v, p in position.items()}
    start = mesh.face_of(face)
    queue = [(tuple(face), start)]
    seen = {start}
    while queue:
        current, here = queue.pop()
        size = len(current)
        for c in range(size):
            a, b = current[c], current[(c + 1) % size]
            if (min(a, b), max(a, b)) in disk.sharp_edges:
                continue
            other = mesh.face_beyond(here, a, b)
            if other is None:
                return None
            ring = mesh.faces[other]
            start = ring.index(b)
            cycle = ring[start:] + ring[:start]  # (b, a, ...)
            if len(cycle) != size:
                return None
            pa, pb = position[a], position[b]
            if size == 3:
                pc = position[current[(c + 2) % 3]]
                new = {cycle[2]: (pa[0] + pb[0] - pc[0], pa[1] + pb[1] - pc[1])}
            else:
                pc, pd = position[current[(c + 2) % 4]], position[current[(c + 3) % 4]]
                new = {cycle[2]: (2 * pa[0] - pd[0], 2 * pa[1] - pd[1]), cycle[3]: (2 * pb[0] - pc[0], 2 * pb[1] - pc[1])}
            if not all(p in wanted for p in new.values()):
                continue
            for v, p in new.items():
                if position.get(v, p) != p or vertex_at.get(p, v) != v:
                    return None
                position[v] = p
                vertex_at[p] = v
            if other not in seen:
                seen.add(other)
                queue.append((cycle, other))
    if disk.kind is not SectorKind.SMOOTH:
        if 0 in position:
            return None
        # Every vertex but the centre is regular by construction (interior, or on a ray with the
        # regular boundary's faces on its side).
        return _with_phantoms(disk, vertex_at, support)
    if not wanted <= set(vertex_at):
        return None
    regular = lattice.regular_valence
    for p in wanted:
        v = vertex_at[p]
        if v in mesh.boundary_vertices or len(mesh.vertex_faces[v]) != regular:
            return None
    return _Unfolded(tuple(vertex_at[p] for p in support))


def _with_phantoms(disk: EVDisk, vertex_at: dict[tuple[int, int], int], support) -> _Unfolded | None:
    """The support with the points the walk did not reach as phantoms (``PHANTOM_STENCILS``), exactly."""
    known: dict[tuple[int, int], Row] = {p: {v: Fraction(1)} for p, v in vertex_at.items()}
    missing = [p for p in support if p not in known]
    stencils = disk.scheme.rules.PHANTOM_STENCILS
    # Generation by generation: a phantom comes from real points where it can (the boundary edge it lies
    # across), from the previous generation's phantoms only where not (Catmull-Clark's corner point).
    # The reflections are not one linear map: a phantom made from phantoms of the same row would differ.
    while missing:
        found: dict[tuple[int, int], Row] = {}
        for p in missing:
            for stencil in stencils:
                parts = [((p[0] + dx, p[1] + dy), w) for (dx, dy), w in stencil.items()]
                if all(q in known for q, _ in parts):
                    row: Row = {}
                    for q, w in parts:
                        for v, x in known[q].items():
                            row[v] = row.get(v, Fraction(0)) + w * x
                    row = {v: x for v, x in row.items() if x != 0}
                    if found.setdefault(p, row) != row:
                        return None  # two boundary edges disagree: not a regular boundary
        if not found:
            return None
        known.update(found)
        missing = [p for p in missing if p not in found]
    if all(p in vertex_at for p in support):
        return _Unfolded(tuple(vertex_at[p] for p in support))
    columns = sorted({v for p in support for v in known[p]})
    position = {v: k for k, v in enumerate(columns)}
    matrix = flint.fmpq_mat(len(support), len(columns))
    for r, p in enumerate(support):
        for v, x in known[p].items():
            matrix[r, position[v]] = flint.fmpq(x.numerator, x.denominator)
    return _Unfolded(tuple(columns), matrix)


# ---------------------------------------------------------------- samples


def _compose(outer: Jacobian, inner: Jacobian) -> Jacobian:
    """Jacobian of the composition: outer (2x2) times inner (2x2)."""
    return tuple(tuple(sum(outer[i][k] * inner[k][j] for k in range(2)) for j in range(2)) for i in range(2))


def ev_face_rows(scheme: SurfaceScheme, valence: int, n: int, samples: list[tuple[int, int]], regular_rows, regular_support,
                 face: tuple[int, ...] | None = None, kind: SectorKind = SectorKind.SMOOTH):
    """Exact rows (values, d/du, d/dv) over the disk's level-0 vertices for samples (i, j) of a disk face.

    ``regular_rows(i, j)`` gives the regular table's (values, du, dv) rows for a
    regular face's sample (Fractions or flint fmpq); ``regular_support`` its column lattice points.
    ``face`` defaults to the EV-corner face; ``kind`` picks a sector disk (``valence`` its faces).
    Returns three lists of rows.
    """
    lattice = scheme.lattice
    disk = _ev_disk(scheme, valence, None, kind)
    face = face or disk.corner_face
    values: list[Row | None] = [None] * len(samples)
    du: list[Row | None] = [None] * len(samples)
    dv: list[Row | None] = [None] * len(samples)
    # Half the samples are mirror images of the other half (the products and the exact
    # numbers they make are most of a table's time): computed once, then permuted.
    mirror = _face_mirror(disk, face)
    copies = {} if mirror is None else _mirrored_samples(samples)
    # work items: (face tuple, level, [(sample index, a, b, jacobian)])
    identity = ((1, 0), (0, 1))
    pending = [(tuple(face), 0, [(k, a, b, identity) for k, (a, b) in enumerate(samples) if k not in copies])]
    tiles: dict[int, list] = {}
    unfold_cache: dict[tuple[int, ...], dict | None] = {}
    while pending:
        current, level, items = pending.pop()
        if level > 64:
            raise RuntimeError("EV recursion did not terminate")
        if current not in unfold_cache:
            unfold_cache[current] = _unfold(disk, current, regular_support, lattice)
        mapping = unfold_cache[current]
        if mapping is not None:
            tiles.setdefault(level, []).append((mapping, items))
            continue
        ordered = _children(disk, current, lattice)
        grouped: dict[int, list] = {}
        corners = {sample: c for c, sample in enumerate(lattice.corners(n))}
        for k, a, b, jac in items:
            if (a, b) in corners and current[corners[(a, b)]] == 0:
                # The EV itself: the limit mask. Its u, v derivatives do not exist in the face's
                # parameterisation unless the subdominant eigenvalue is 1/2; they stay None.
                values[k] = dict(disk.limit)
                continue
            child, a2, b2, local = lattice.child_sample(n, a, b)
            grouped.setdefault(child, []).append((k, a2, b2, _compose(local, jac)))
        for child, child_items in grouped.items():
            sub = ordered[child]
            if sub is None:
                raise ValueError(f"internal: the EV disk is too small for {scheme.name!r} at n = {n}")
            pending.append((sub, level + 1, child_items))
    powers = _PowerRows(disk, {level: {v for mapping, _ in entries for v in mapping.columns}
                               for level, entries in tiles.items()})
    for level, entries in tiles.items():
        for mapping, items in entries:
            blocks = [regular_rows(a, b) for _, a, b, _ in items]
            tile = powers.tile(level, list(mapping.columns), mapping.combination)
            for (k, _, _, _), row in zip(items, tile.rows(tile.product([block[0] for block in blocks]))):
                values[k] = row
            if blocks[0][1] is None:
                continue
            jac = items[0][3]  # one child path per tile, so one Jacobian
            # d/du = du'/du d/du' + dv'/du d/dv', with jac = d(u', v')/d(u, v). Mixed on the
            # regular weights, before the product: they are the smaller matrices.
            mixed_u = tile.product([_mix(jac[0][0], block[1], jac[1][0], block[2]) for block in blocks])
            mixed_v = tile.product([_mix(jac[0][1], block[1], jac[1][1], block[2]) for block in blocks])
            for (k, _, _, _), row_u, row_v in zip(items, tile.rows(mixed_u), tile.rows(mixed_v)):
                du[k], dv[k] = row_u, row_v
    for copy, source in copies.items():
        # N_sigma(v)(b, a) = N_v(a, b): so d/du at the image is d/dv at the source, and vice versa.
        values[copy] = _permuted(values[source], mirror)
        du[copy], dv[copy] = _permuted(dv[source], mirror), _permuted(du[source], mirror)
    return values, du, dv


@lru_cache(maxsize=64)  # per disk and face, not per resolution: it compares all of S (read the result only)
def _face_mirror(disk: EVDisk, face: tuple[int, ...]) -> list[int] | None:
    """The disk's reflection that fixes ``face``'s EV corner and swaps its two edges there, or None.

    As a permutation sigma of the disk vertices, for the EV-corner face only:
    sector s, lattice point (i, j) goes to sector -s, point (j, i). The
    table's samples (a, b) and (b, a) are then mirror images, provided the
    refinement S commutes with sigma, which is checked (every scheme here has
    symmetric rules, so a failure means a scheme that does not: no mirror).
    """
    if face != disk.corner_face or disk.kind is not SectorKind.SMOOTH:
        return None
    index = disk.index
    k = disk.valence
    mirror = []
    for s, i, j in disk.coordinates:
        image = index.get(canonical_coordinate(k, -s % k, j, i))
        if image is None:
            return None
        mirror.append(image)
    # The face's corners in the order the samples' (u, v) assume: u runs to corner 1, v to the last.
    if [mirror[v] for v in face] != [face[0]] + list(reversed(face[1:])):
        return None
    if any(disk.step[mirror[v]] != _permuted(row, mirror) for v, row in enumerate(disk.step)):
        return None
    return mirror


def _mirrored_samples(samples: list[tuple[int, int]]) -> dict[int, int]:
    """``{k: m}``: sample k = (a, b) with a < b is the mirror image of sample m = (b, a)."""
    position = {sample: k for k, sample in enumerate(samples)}
    return {k: position[(b, a)] for k, (a, b) in enumerate(samples) if a < b and (b, a) in position}


def _permuted(row: Row | None, vertices: list[int]) -> Row | None:
    return None if row is None else {vertices[v]: x for v, x in row.items()}


@lru_cache(maxsize=64)
def _flint_step(disk: EVDisk) -> tuple[dict, ...]:
    """S with rational entries as flint fmpq (C arithmetic); field entries stay FieldElements."""
    return tuple(
        {u: w if isinstance(w, FieldElement) else flint.fmpq(w.numerator, w.denominator) for u, w in row.items()}
        for row in disk.step
    )


def _mix(a: int, first, b: int, second) -> list:
    """``a first + b second`` for rows of exact rationals (Jacobian entries are often 0)."""
    if b == 0:
        return [a * x for x in first]
    if a == 0:
        return [b * y for y in second]
    return [a * x + b * y for x, y in zip(first, second)]


class _PowerRows:
    """Rows of S^l over the level-0 disk vertices that the tiles need, one matrix product per level.

    ``V_l`` are the vertices whose level-l rows are needed: the tiles' at level
    l and those the rows at level l + 1 are combined from. Then
    ``R_l = S[V_l, V_(l-1)] R_(l-1)`` with ``R_0 = I``, each a list of rational
    matrices, one per power of c (S may have entries in Q(c)). Dense flint
    products beat combining sparse rows entry by entry in Python, though S is sparse.
    """

    def __init__(self, disk: EVDisk, needed: dict[int, set[int]]):
        step = _flint_step(disk)
        top = max(needed)
        wanted = {top: set(needed[top])}
        for level in range(top, 0, -1):
            wanted[level - 1] = set(needed.get(level - 1, ())) | {u for v in wanted[level] for u in step[v]}
        self.vertices = {level: sorted(vertices) for level, vertices in wanted.items()}
        self.position = {level: {v: i for i, v in enumerate(vertices)} for level, vertices in self.vertices.items()}
        self.targets = self.vertices[0]
        self.field = _single_field(step[v] for vertices in self.vertices.values() for v in vertices)
        self.degree = self.field.degree if self.field is not None else 1
        # c^m for m >= degree in the power basis: how products of two polynomials in c reduce.
        self.reductions = {m: (self.field.generator ** m).poly.coeffs() for m in range(self.degree, 2 * self.degree - 1)}
        size = len(self.targets)
        matrices = [flint.fmpq_mat(size, size, [int(i == j) for i in range(size) for j in range(size)])] + [None] * (self.degree - 1)
        self.entries = {0: _entries(matrices)}
        for level in range(1, top + 1):
            matrices = self._times(self._step_matrices(step, level), matrices)
            self.entries[level] = _entries(matrices)

    def _step_matrices(self, step, level: int) -> list:
        """``S[V_level, V_(level-1)]`` per power of c (None for a power > 0 without entries)."""
        rows, columns = self.vertices[level], self.position[level - 1]
        width = len(columns)
        entries = [[0] * (len(rows) * width) for _ in range(self.degree)]
        used = [False] * self.degree
        for i, v in enumerate(rows):
            for u, w in step[v].items():
                at = i * width + columns[u]
                if isinstance(w, FieldElement):
                    for power, part in enumerate(w.poly.coeffs()):
                        entries[power][at] = part
                        used[power] = True
                else:
                    entries[0][at] = w
                    used[0] = True
        return [flint.fmpq_mat(len(rows), width, part) if any_used or power == 0 else None
                for power, (part, any_used) in enumerate(zip(entries, used))]

    def _times(self, left: list, right: list) -> list:
        """The product of two matrix polynomials in c, reduced mod the minimal polynomial (None is zero)."""
        products: list = [None] * (2 * self.degree - 1)
        for i, a in enumerate(left):
            for j, b in enumerate(right):
                if a is not None and b is not None:
                    products[i + j] = _plus(products[i + j], a * b)
        result = products[: self.degree]
        for power, reduction in self.reductions.items():
            if products[power] is not None:
                for k, coefficient in enumerate(reduction):
                    if coefficient:
                        result[k] = _plus(result[k], products[power] * coefficient)
        return result

    def tile(self, level: int, vertices: list[int], combination=None) -> "_Tile":
        """The tile whose basis rows are the level-l rows of ``vertices`` (combined by ``combination``, an
        fmpq matrix of the weights' columns x vertices, where the weights' columns are phantom points)."""
        width = len(self.targets)
        position = self.position[level]
        matrices = []
        for entries in self.entries[level]:
            if entries is None:  # this power of c is zero throughout
                matrices.append(flint.fmpq_mat(len(vertices), width))
                continue
            part = [x for v in vertices for x in entries[position[v] * width : (position[v] + 1) * width]]
            matrices.append(flint.fmpq_mat(len(vertices), width, part))
        # A tile without powers of c keeps to rational arithmetic, as the rows it makes are rational.
        while len(matrices) > 1 and not any(matrices[-1].entries()):
            matrices.pop()
        return _Tile(self.targets, matrices, self.field if len(matrices) > 1 else None, combination)


def _entries(matrices: list) -> list:
    return [None if m is None else m.entries() for m in matrices]


def _plus(total, term):
    return term if total is None else total + term


def _single_field(rows):
    """The one cosine field of the FieldElement weights in these rows, or None if all are rational."""
    fields = {w.field for row in rows for w in row.values() if isinstance(w, FieldElement)}
    if len(fields) > 1:
        raise ValueError(f"internal: disk weights from several fields {sorted(f.K for f in fields)}")
    return fields.pop() if fields else None


class _Tile:
    """A regular tile's support expanded to level-0 control points: ``B`` with one matrix per power of c.

    Rows ``W @ B`` for rational weights W split into one exact flint product
    per power of c (entries of B may lie in Q(c)), so a tile costs a few
    matrix products, not a Python loop over samples.
    """

    def __init__(self, targets: list[int], matrices: list[flint.fmpq_mat], field, combination=None):
        self.targets = targets
        self.matrices = matrices
        self.field = field
        self.degree = len(matrices)
        self.combination = combination
        self.size = matrices[0].nrows() if combination is None else combination.nrows()

    def product(self, weights: list) -> list[flint.fmpq_mat]:
        """``W @ B`` (``W @ C @ B`` with phantom points) per power of c, for rows W of Fractions or of fmpq."""
        entries = [w if type(w) is flint.fmpq else flint.fmpq(w.numerator, w.denominator) for row in weights for w in row]
        left = flint.fmpq_mat(len(weights), self.size, entries)
        if self.combination is not None:
            left = left * self.combination
        return [left * matrix for matrix in self.matrices]

    def rows(self, products: list[flint.fmpq_mat]) -> list[Row]:
        # Bulk entries() is cheaper than indexing an fmpq_mat entry by entry; this
        # loop makes every exact number of a table, so it is kept tight.
        width, targets = len(self.targets), self.targets
        parts = [product.entries() for product in products]
        starts = range(0, products[0].nrows() * width, width)
        if self.degree == 1:  # fraction(q), inlined
            return [{t: coprime_fraction(int(q.p), int(q.q)) for t, q in zip(targets, parts[0][start : start + width]) if q}
                    for start in starts]
        result: list[Row] = []
        for start in starts:
            row: Row = {}
            for t, coefficients in zip(targets, zip(*(part[start : start + width] for part in parts))):
                if any(coefficients[1:]):
                    row[t] = self.field.from_coefficients(coefficients)
                elif coefficients[0]:
                    row[t] = fraction(coefficients[0])  # what _simplify makes of a rational element
            result.append(row)
        return result
