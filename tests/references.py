"""Independent exact references for the tests (no code from subdiv_jax.exact)."""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache
from math import comb, factorial


def bspline_closed_form(degree: int, start: int, t: Fraction, derivative: int = 0) -> Fraction:
    """Cardinal B-spline on [start, start + degree + 1] by the truncated-power formula.

    N^(j)(t) = 1/(degree - j)! sum_k (-1)^k binom(degree+1, k) (t - start - k)_+^(degree - j).
    """
    power = degree - derivative
    total = Fraction(0)
    for k in range(degree + 2):
        x = t - start - k
        if x > 0 or (x == 0 and power == 0):
            total += (-1) ** k * comb(degree + 1, k) * x**power
    return total / factorial(power)


def refine_delta(mask: list[Fraction], start: int, arity: int, levels: int) -> dict[int, Fraction]:
    """Coefficients p^L with N(t) = sum_m p^L_m N(arity^L t - m), by refining a delta L times."""
    coefficients = {0: Fraction(1)}
    for _ in range(levels):
        refined: dict[int, Fraction] = {}
        for i, c in coefficients.items():
            for offset, s in enumerate(mask):
                j = arity * i + start + offset
                refined[j] = refined.get(j, Fraction(0)) + c * s
        coefficients = refined
    return coefficients


def open_grid(low: Fraction, high: Fraction, n: int) -> set[Fraction]:
    """All k/n with low < k/n < high."""
    from math import ceil, floor

    return {Fraction(k, n) for k in range(floor(low * n) + 1, ceil(high * n)) if low < Fraction(k, n) < high}


@lru_cache(maxsize=None)
def _box_spline(directions: tuple[tuple[int, int], ...], x: tuple[Fraction, Fraction], probe: tuple[int, int]) -> Fraction:
    """Bivariate box spline M_X(x) by de Boor's recurrence.

    M_X(x) = 1/(#X - 2) sum_xi [t_xi M_{X-xi}(x) + (1 - t_xi) M_{X-xi}(x - xi)],
    for any x = sum t_xi xi; a basis X gives 1/|det X| on the box X [0, 1]^2.
    The base boxes are evaluated at x + eps * probe (eps -> 0+, probe parallel to
    no direction), so every point is generic and the recurrence holds; for a
    continuous M_X that limit is M_X(x).
    """
    basis = None
    for a in range(len(directions)):
        for b in range(a + 1, len(directions)):
            p, q = directions[a], directions[b]
            if p[0] * q[1] - p[1] * q[0] != 0:
                basis = (a, b)
                break
        if basis:
            break
    if basis is None:
        raise ValueError("directions do not span the plane")
    p, q = directions[basis[0]], directions[basis[1]]
    det = p[0] * q[1] - p[1] * q[0]
    # x = s p + t q
    s = (x[0] * q[1] - x[1] * q[0]) / det
    t = (p[0] * x[1] - p[1] * x[0]) / det
    if len(directions) == 2:
        ds = Fraction(probe[0] * q[1] - probe[1] * q[0], det)
        dt = Fraction(p[0] * probe[1] - p[1] * probe[0], det)

        def inside(c: Fraction, dc: Fraction) -> bool:
            return (c > 0 or (c == 0 and dc > 0)) and (c < 1 or (c == 1 and dc < 0))

        return Fraction(1, abs(det)) if inside(s, ds) and inside(t, dt) else Fraction(0)
    weights = [Fraction(0)] * len(directions)
    weights[basis[0]], weights[basis[1]] = s, t
    total = Fraction(0)
    for k, xi in enumerate(directions):
        rest = directions[:k] + directions[k + 1 :]
        if not any(r[0] * u[1] - r[1] * u[0] for r in rest for u in rest):
            continue  # M_{X - xi} is not a function; its weight is zero in the recurrence for this x
        shifted = (x[0] - xi[0], x[1] - xi[1])
        total += weights[k] * _box_spline(rest, x, probe) + (1 - weights[k]) * _box_spline(rest, shifted, probe)
    return total / (len(directions) - 2)


def box_spline(directions, x, probe=(3, 1)) -> Fraction:
    """Bivariate box spline M_X(x); see :func:`_box_spline` (memoised)."""
    return _box_spline(tuple(tuple(d) for d in directions), (Fraction(x[0]), Fraction(x[1])), tuple(probe))


def read_obj(path) -> tuple[list[list[float]], list[tuple[int, ...]]]:
    """Vertex positions and polygon faces (0-based) from the v/f records of an OBJ file."""
    vertices, faces = [], []
    with open(path) as handle:
        for line in handle:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                vertices.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                faces.append(tuple(int(token.split("/")[0]) - 1 for token in parts[1:]))
    return vertices, faces


def lattice_torus(size: int, triangles: bool) -> tuple[list[tuple[int, ...]], dict[int, tuple[int, int]]]:
    """A regular size x size torus: quads, or triangles split along the (1,1) diagonal.

    Returns the faces and the lattice position of every vertex.
    """
    def vid(i: int, j: int) -> int:
        return (i % size) * size + (j % size)

    faces = []
    for i in range(size):
        for j in range(size):
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            faces += [(a, b, c), (a, c, d)] if triangles else [(a, b, c, d)]
    return faces, {vid(i, j): (i, j) for i in range(size) for j in range(size)}


def limit_stencil(scheme: str, mesh, vertex: int) -> dict:
    """Textbook limit stencils (Loop: chi = 1/(3/(8 beta) + K); Catmull-Clark: K/(K+5), 4/(K(K+5)), 1/(K(K+5)))."""
    from subdiv_jax.exact.refinement import exact_weight
    from subdiv_jax.rules import loop, loop_warren

    if scheme in ("butterfly", "kobbelt", "bilinear"):
        return {vertex: Fraction(1)}
    if mesh.has_edge_instances and scheme != "catmull-clark":  # parallel edges: one ring position per edge
        neighbours = [sum(mesh.edges[e]) - vertex for e in mesh.vertex_edges[vertex]]
        k = len(neighbours)
        beta = exact_weight((loop if scheme == "loop" else loop_warren).beta(k, minimum=2))
        chi = 1 / (Fraction(3, 8) / beta + k)
        stencil = {vertex: 1 - k * chi}
        for w in neighbours:
            stencil[w] = stencil.get(w, Fraction(0)) + chi
        return stencil
    ring = mesh.ring(vertex)
    k = ring.valence
    if scheme == "catmull-clark":
        stencil = {vertex: Fraction(k, k + 5), **{w: Fraction(4, k * (k + 5)) for w in ring.neighbours}}
        for f in ring.faces:  # accumulated: next to a valence-2 vertex one vertex is opposite in two faces
            opposite = mesh.next_in_face(f, vertex, 2)
            stencil[opposite] = stencil.get(opposite, Fraction(0)) + Fraction(1, k * (k + 5))
        return stencil
    beta = exact_weight((loop if scheme == "loop" else loop_warren).beta(k))
    chi = 1 / (Fraction(3, 8) / beta + k)
    return {vertex: 1 - k * chi, **{w: chi for w in ring.neighbours}}


def sharp_limit_stencil(scheme: str, mesh, features, vertex: int) -> dict | None:
    """The limit mask at a vertex of a mesh with infinitely sharp features (``features`` sharpened, as
    ``Refinement.features``): corner 1, crease (1/6, 2/3, 1/6) on its two sharp edges, smooth
    :func:`limit_stencil`; None at a dart (no closed form)."""
    if scheme == "bilinear":
        return {vertex: Fraction(1)}
    sharp = [sum(e) - vertex for e in features.edges if vertex in e]
    if features.vertex(vertex) > 0 or len(sharp) > 2:
        return {vertex: Fraction(1)}
    if len(sharp) == 2:
        return {vertex: Fraction(2, 3), sharp[0]: Fraction(1, 6), sharp[1]: Fraction(1, 6)}
    if sharp:
        return None
    return limit_stencil(scheme, mesh, vertex)


def coarse_row(steps, row: dict) -> dict:
    """A row over the finest level's vertices as a row over the coarsest's, through the steps' exact rows."""
    for step in reversed(steps):
        expanded: dict = {}
        for v, w in row.items():
            for u, x in step.rows[v].items():
                expanded[u] = expanded.get(u, Fraction(0)) + w * x
        row = expanded
    return row


def child_sample(lattice, n, a, b):
    """Child index (refinement.py order) and numerators of the sample (a/n, b/n)."""
    if lattice == "triangle":
        if 2 * (a + b) <= n:
            return 0, 2 * a, 2 * b
        if 2 * a >= n:
            return 1, 2 * a - n, 2 * b
        if 2 * b >= n:
            return 2, 2 * a, 2 * b - n
        return 3, n - 2 * a, n - 2 * b
    if 2 * a <= n and 2 * b <= n:
        return 0, 2 * a, 2 * b
    if 2 * b <= n:
        return 1, 2 * b, 2 * n - 2 * a
    if 2 * a > n and 2 * b > n:
        return 2, 2 * n - 2 * a, 2 * n - 2 * b
    return 3, 2 * n - 2 * b, 2 * a



def dyadic_sample_vertex(steps, lattice, face: int, n: int, a: int, b: int) -> int:
    """The fine vertex that sample (a/n, b/n) of ``face`` becomes after the refinement ``steps`` (n = 2^len(steps)).

    After L halvings the sample is a corner (0, 0), (1, 0), (1, 1) or (0, 1) of its final face.
    """
    size = n
    for step in steps:
        child, a, b = child_sample(lattice, size, a, b)
        face = step.children[face][child]
    corner = {(0, 0): 0, (size, 0): 1, (size, size): 2, (0, size): 3 if lattice == "quad" else 2}[(a, b)]
    return steps[-1].mesh.faces[face][corner]


def read_shape_features(path):
    """The sharp features of an OpenSubdiv regression shape from its ``t`` tag lines.

    ``t NAME ni/nf/ns ints floats strings``: crease (vertex pairs; one weight
    for all or one per pair), corner (vertices; the same), hole (faces),
    interpolateboundary (0 none, 1 edge and corner, 2 edge only), creasemethod
    (normal | chaikin), smoothtriangles (catmark | smooth); the mapping of
    OpenSubdiv's ``regression/common/far_utils.h``: a later tag overrides an
    earlier one, negative weights are 0, and decimal weights are the exact
    rationals of their text. Face-varying tags are ignored (no geometry).
    """
    from subdiv_jax.rules.sharpness import (
        BoundaryInterpolation,
        CreaseMethod,
        SharpFeatures,
        SubdivisionOptions,
        TriangleSubdivision,
    )

    edges, vertices, holes = {}, {}, set()
    options = {}
    with open(path) as handle:
        for line in handle:
            parts = line.split()
            if not parts or parts[0] != "t":
                continue
            name, counts, values = parts[1], parts[2], parts[3:]
            ni, nf, ns = (int(c) for c in counts.split("/"))
            ints = [int(x) for x in values[:ni]]
            floats = [max(Fraction(x), Fraction(0)) for x in values[ni : ni + nf]]
            strings = values[ni + nf : ni + nf + ns]
            if name == "crease":
                for j in range(0, len(ints) - 1, 2):
                    a, b = ints[j], ints[j + 1]
                    edges[(min(a, b), max(a, b))] = floats[j // 2] if len(floats) > 1 else floats[0]
            elif name == "corner":
                for j, v in enumerate(ints):
                    vertices[v] = floats[j] if len(floats) > 1 else floats[0]
            elif name == "hole":
                holes.update(ints)
            elif name == "interpolateboundary":
                options["boundary"] = {0: BoundaryInterpolation.NONE, 1: BoundaryInterpolation.EDGE_AND_CORNER,
                                       2: BoundaryInterpolation.EDGE_ONLY}[ints[0]]
            elif name == "creasemethod":
                options["crease_method"] = {"normal": CreaseMethod.UNIFORM, "chaikin": CreaseMethod.CHAIKIN}[strings[0]]
            elif name == "smoothtriangles":
                options["triangles"] = {"catmark": TriangleSubdivision.CATMARK, "smooth": TriangleSubdivision.SMOOTH}[strings[0]]
            elif name != "facevaryinginterpolateboundary":
                raise ValueError(f"unknown tag {name!r} in {path}")
    return SharpFeatures(edges, vertices, frozenset(holes), SubdivisionOptions(**options))


def build_driver(source, build_dir, header: str, libraries: list[str]):
    """Compile a C++ test driver against an installed library once per ``build_dir``.

    Returns the program's path, or None where g++, the library's ``header`` or the
    link fails (the caller skips its test).
    """
    import shutil
    import subprocess
    from pathlib import Path

    source = Path(source)
    program = Path(build_dir) / source.stem
    if not program.exists():
        if shutil.which("g++") is None or not Path(header).exists():
            return None
        built = subprocess.run(["g++", "-O1", "-std=c++17", "-o", str(program), str(source), *libraries],
                               capture_output=True, text=True)
        if built.returncode != 0:
            return None
    return program


def openmesh_butterfly(vertices, faces, levels: int, build_dir):
    """Refine a triangle mesh with OpenMesh's ``ModifiedButterflyT`` (Debian's libopenmesh-dev), via
    ``tests/openmesh/butterfly_refine.cpp``.

    Returns the points of levels 1..levels in OpenMesh's vertex order (float64), or None where g++
    or OpenMesh is missing. ``build_dir`` caches the compiled program.
    """
    import subprocess
    from pathlib import Path

    import numpy as np

    program = build_driver(Path(__file__).parent / "openmesh" / "butterfly_refine.cpp", build_dir,
                           "/usr/include/OpenMesh/Tools/Subdivider/Uniform/ModifiedButterFlyT.hh",
                           ["-lOpenMeshTools", "-lOpenMeshCore"])
    if program is None:
        return None
    lines = [str(levels), str(len(vertices))] + [" ".join(repr(float(x)) for x in p) for p in vertices]
    lines += [str(len(faces))] + [" ".join(map(str, (len(f), *f))) for f in faces]
    run = subprocess.run([str(program)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    tokens = iter(run.stdout.split("\n"))
    result = []
    for _ in range(levels):
        _, _, count = next(tokens).split()
        result.append(np.array([[float(x) for x in next(tokens).split()] for _ in range(int(count))]))
    return result


def far_refinement(vertices, faces, features, scheme: str, levels: int, build_dir):
    """Refine with OpenSubdiv's Far itself (Debian's libosd-dev), via ``tests/opensubdiv_far/far_refine.cpp``.

    Returns ``[(points, faces, holes)]`` for levels 1..levels in Far's vertex
    order (float64 arithmetic, Far's own masks), or None where g++ or the
    library is missing. ``build_dir`` caches the compiled program.
    """
    import subprocess
    from pathlib import Path

    import numpy as np

    from subdiv_jax.rules.sharpness import BoundaryInterpolation, CreaseMethod, TriangleSubdivision

    program = build_driver(Path(__file__).parent / "opensubdiv_far" / "far_refine.cpp", build_dir,
                           "/usr/include/opensubdiv/far/primvarRefiner.h", ["-losdCPU"])
    if program is None:
        return None
    options = features.options
    header = [
        {"bilinear": 0, "catmull-clark": 1, "loop": 2}[scheme],
        {BoundaryInterpolation.NONE: 0, BoundaryInterpolation.EDGE_ONLY: 1, BoundaryInterpolation.EDGE_AND_CORNER: 2}[options.boundary],
        {CreaseMethod.UNIFORM: 0, CreaseMethod.CHAIKIN: 1}[options.crease_method],
        {TriangleSubdivision.CATMARK: 0, TriangleSubdivision.SMOOTH: 1}[options.triangles],
        levels,
    ]
    lines = [" ".join(map(str, header)), str(len(vertices))]
    lines += [" ".join(repr(float(x)) for x in p) for p in vertices]
    lines += [str(len(faces))] + [" ".join(map(str, (len(f), *f))) for f in faces]
    lines += [str(len(features.edges))] + [f"{a} {b} {float(s)!r}" for (a, b), s in features.edges.items()]
    lines += [str(len(features.vertices))] + [f"{v} {float(s)!r}" for v, s in features.vertices.items()]
    lines += [str(len(features.holes))] + [str(f) for f in sorted(features.holes)]
    run = subprocess.run([str(program)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    tokens = iter(run.stdout.split("\n"))
    result = []
    for _ in range(levels):
        _, _, nv, nf = next(tokens).split()
        points = np.array([[float(x) for x in next(tokens).split()] for _ in range(int(nv))])
        level_faces, holes = [], set()
        for f in range(int(nf)):
            numbers = [int(x) for x in next(tokens).split()]
            level_faces.append(tuple(numbers[1 : 1 + numbers[0]]))
            if numbers[-1]:
                holes.add(f)
        result.append((points, level_faces, holes))
    return result
