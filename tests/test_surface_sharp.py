"""Open cages and infinitely sharp features on whole cages: topology, exactness, JAX transformations."""

from __future__ import annotations

from fractions import Fraction

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads
from references import child_sample, coarse_row, dyadic_sample_vertex, sharp_limit_stencil

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.exact.refinement import refine, sharpened_features
from subdiv_jax.rules.sharpness import SharpFeatures
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.layout import surface_layout
from subdiv_jax.topology.patches import mesh_face_rows

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
SCHEMES = {"catmark": "catmull-clark", "loop": "loop", "bilinear": "bilinear"}
# The regression shapes whose features are all infinitely sharp (or none) and that are manifold.
INFINITELY_SHARP = [
    "bilinear_cube", "bilinear_nonplanar", "bilinear_nonquads0", "bilinear_nonquads1", "catmark_cube",
    "catmark_cube_corner4", "catmark_edgecorner", "catmark_edgenone", "catmark_flap", "catmark_flap2",
    "catmark_gregory_test1", "catmark_hole_test1", "catmark_inf_crease0", "catmark_inf_crease1", "catmark_nonquads",
    "catmark_pole8", "catmark_pyramid", "catmark_quadstrips", "catmark_smoothtris0", "catmark_smoothtris1",
    "catmark_tent", "catmark_toroidal_tet", "catmark_torus", "catmark_val2_interior", "catmark_xord_boundary",
    "catmark_xord_interior", "loop_cube",
    "loop_cube_asymmetric", "loop_cubes_infsharp", "loop_icos_infsharp", "loop_icosahedron", "loop_pole8",
    "loop_saddle_edgecorner", "loop_saddle_edgeonly", "loop_tetrahedron", "loop_toroidal_tet",
    "loop_triangle_edgecorner", "loop_triangle_edgenone", "loop_xord_boundary", "loop_xord_interior",
]


def _scheme(name: str) -> str:
    return SCHEMES[name.split("_")[0]]


def _surface_topology(faces, num_vertices) -> tuple[int, int, set]:
    """(Euler characteristic, boundary loops, directed edges) of a polygon soup (checks orientation)."""
    directed = set()
    for face in faces:
        for a, b in zip(face, face[1:] + face[:1]):
            assert (a, b) not in directed, f"edge {a}->{b} twice: not an oriented manifold"
            directed.add((a, b))
    edges = {frozenset(e) for e in directed}
    boundary = {(a, b) for a, b in directed if (b, a) not in directed}
    following = {}
    for a, b in boundary:
        following.setdefault(a, []).append(b)
    loops, seen = 0, set()
    for start in boundary:
        if start in seen:
            continue
        loops += 1
        edge = start
        while edge not in seen:
            seen.add(edge)
            edge = (edge[1], following[edge[1]][0])
    used = {v for face in faces for v in face}
    return len(used) - len(edges) + len(faces), loops, boundary


@pytest.mark.parametrize("name", INFINITELY_SHARP)
def test_shapes_tessellate_as_manifolds_with_the_cages_topology(name):
    cage = load_cage(SHAPES / f"{name}.obj")
    scheme = _scheme(name)
    layout = surface_layout(cage, scheme, 2, progress=False)
    holes = sharpened_features(cage.mesh, scheme, cage.features).holes
    surface_faces = [tuple(face) for f, face in enumerate(cage.faces) if f not in holes]
    want_euler, want_loops, _ = _surface_topology(surface_faces, len(cage.vertices))
    triangles = [tuple(int(v) for v in t) for t in layout.triangles]
    euler, loops, boundary = _surface_topology(triangles, layout.num_points)
    assert (euler, loops) == (want_euler, want_loops)
    assert set(layout.patch_face.tolist()) == set(range(len(cage.faces))) - holes


# Semi-sharp shapes, uniform and Chaikin, integer and fractional sharpness (small enough for the suite).
SEMI_SHARP = [
    "catmark_chaikin0", "catmark_chaikin1", "catmark_chaikin2", "catmark_cube_corner0", "catmark_cube_corner1",
    "catmark_cube_corner2", "catmark_cube_corner3", "catmark_cube_creases0", "catmark_cube_creases1",
    "catmark_cube_creases2", "catmark_cubes_infsharp", "catmark_dart_edgecorner", "catmark_dart_edgeonly",
    "catmark_edgeonly", "catmark_hole_test2", "catmark_pyramid_creases0", "catmark_pyramid_creases1",
    "catmark_tent_creases0", "catmark_tent_creases1", "catmark_torus_creases0", "loop_chaikin0", "loop_chaikin1",
    "loop_cube_creases0", "loop_cube_creases1", "loop_triangle_edgeonly",
]


@pytest.mark.parametrize("name", SEMI_SHARP)
def test_semi_sharp_shapes_tessellate_as_manifolds_with_the_cages_topology(name):
    test_shapes_tessellate_as_manifolds_with_the_cages_topology(name)


# Small shapes with boundaries, creases, corners, darts and holes for the exact check; the semi-sharp ones
# have sharpness <= 2 (decayed after the 2 steps), 0.7 and 1.4 fractional.
EXACT = ["catmark_flap", "catmark_tent", "catmark_edgecorner", "catmark_inf_crease0", "catmark_hole_test1",
         "catmark_cube_corner4", "loop_saddle_edgecorner", "loop_triangle_edgeonly", "loop_icos_infsharp",
         "bilinear_nonplanar", "catmark_cube_creases0", "catmark_tent_creases0", "catmark_cube_corner0",
         "catmark_cube_corner1", "catmark_dart_edgeonly", "catmark_val2_interior"]


@pytest.mark.parametrize("name", EXACT)
def test_dyadic_samples_equal_refinement_then_limit_masks(name):
    """At n = 4 every sample is 2 exact refinement steps (with the features) and the limit mask at the fine
    vertex (corner, crease, smooth; darts skipped): the tables, the matching and the hierarchy agree."""
    cage = load_cage(SHAPES / f"{name}.obj")
    scheme = _scheme(name)
    lattice = surface_scheme(scheme).lattice
    features = sharpened_features(cage.mesh, scheme, cage.features)
    meshes, steps = [cage.mesh], []
    for _ in range(2):
        steps.append(refine(meshes[-1], scheme, features=features))
        features = steps[-1].features
        meshes.append(steps[-1].mesh)
    checked = 0
    for f, face in enumerate(cage.faces):
        if len(face) != lattice.face_size or f in sharpened_features(cage.mesh, scheme, cage.features).holes:
            continue
        rows = mesh_face_rows(cage.mesh, scheme, f, 4, features=cage.features)
        for (i, j), got in zip(rows.samples, rows.values):
            a, b, g, size = i, j, f, 4
            for step in steps:
                child, a, b = child_sample(lattice.name, size, a, b)
                g = step.children[g][child]
            corner = {(0, 0): 0, (4, 0): 1, (4, 4): 2, (0, 4): 3 if not lattice.triangular else 2}[(a, b)]
            vertex = meshes[-1].faces[g][corner]
            row = sharp_limit_stencil(scheme, meshes[-1], features, vertex)
            if row is None:
                continue  # a dart at a cage vertex
            row = coarse_row(steps, row)
            assert {v: w for v, w in row.items() if w} == got, (f, i, j)
            checked += 1
    assert checked > 0


def test_open_cage_gradients_and_transformations(x64):
    import jax

    vertices = [(i, j, 0.1 * ((i * 7 + j * 3) % 5)) for j in range(4) for i in range(4)]
    faces = [(j * 4 + i, j * 4 + i + 1, (j + 1) * 4 + i + 1, (j + 1) * 4 + i) for j in range(3) for i in range(3)]
    from subdiv_jax.topology.features import sharp_features

    cage = Cage.from_arrays(vertices, faces, features=sharp_features(creases=[(5, 6), (6, 7)], crease_sharpness=10,
                                                                     corners=[0], corner_sharpness=10))
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    control = jnp.asarray(cage.vertices)
    check_grads(surface.points, (control,), order=1, modes=("fwd", "rev"))
    batch = jnp.stack([control, 2 * control])
    out = jax.jit(jax.vmap(surface.points))(batch)
    np.testing.assert_allclose(np.asarray(out[1]), 2 * np.asarray(out[0]), rtol=1e-12)
    points = np.asarray(surface.points(control))
    assert np.isfinite(np.asarray(surface.normals(control))).all()
    # The corner is interpolated; the crease's end points are smooth boundary / crease points.
    assert any(np.array_equal(p, np.asarray(vertices[0], dtype=float)) for p in points)


@pytest.mark.parametrize("scheme", ["butterfly", "kobbelt"])
def test_schemes_without_sharp_rules_refuse_tagged_cages(scheme):
    """Open cages are evaluated with these schemes' own boundary rules (test_surface_interpolatory_boundary.py)."""
    load_cage(SHAPES / ("catmark_xord_boundary.obj" if scheme == "kobbelt" else "loop_saddle_edgeonly.obj")).check(scheme)
    tagged = load_cage(SHAPES / ("catmark_cube_corner4.obj" if scheme == "kobbelt" else "loop_cubes_infsharp.obj"))
    with pytest.raises(ValueError, match="sharp features"):
        tagged.check(scheme)


@pytest.mark.parametrize("name", ["catmark_flap", "catmark_cube_corner4", "catmark_hole_test1", "loop_saddle_edgeonly",
                                  "loop_icos_infsharp", "catmark_xord_boundary", "catmark_val2_interior"])
def test_surface_samples_equal_the_exact_rows(x64, name):
    """The float tables the layout gathers (from the disk cache too) are the exact rows, rounded."""
    cage = load_cage(SHAPES / f"{name}.obj")
    scheme = _scheme(name)
    surface = Surface(cage, scheme, 3, progress=False)
    layout = surface.layout
    control = np.random.default_rng(1).normal(size=(len(cage.vertices), 3))
    got = np.asarray(surface.sample_values(jnp.asarray(control)))
    cache = {}
    for s, (p, (i, j)) in enumerate(zip(layout.sample_patch, layout.sample_ij)):
        f, c, r = int(layout.patch_face[p]), int(layout.patch_subface[p]), int(layout.sample_n[s])
        if (f, c, r) not in cache:
            rows = mesh_face_rows(cage.mesh, scheme, f, r, None if c < 0 else c, features=cage.features)
            cache[(f, c, r)] = dict(zip(rows.samples, rows.values))
        want = sum(float(w) * control[v] for v, w in cache[(f, c, r)][(int(i), int(j))].items())
        np.testing.assert_allclose(got[s], want, rtol=0, atol=1e-12)


def test_the_documented_example_runs(x64):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "src" / "sharp.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "sharp.md", "exec"), {})


@pytest.mark.parametrize("scheme, path", [("catmull-clark", "catmark_cube.obj"), ("loop", "loop_cube.obj")])
def test_a_sharpness_2_crease_is_two_exact_steps_then_the_smooth_tables(scheme, path):
    """Row by row (values and derivatives, exactly): the cage's rows equal the rows of its level-2 mesh, whose
    features have decayed (the smooth surface's tables), taken back through the two exact crease steps."""
    from subdiv_jax.topology.features import sharp_features

    base = load_cage(SHAPES / path)
    edges = [e for e in base.mesh.edges if 0 in e]  # every edge at vertex 0: a crease vertex of 3+ edges (corner)
    cage = base.with_features(sharp_features(edges[:2], 2))
    features = sharpened_features(cage.mesh, scheme, cage.features)
    mesh = cage.mesh
    for _ in range(2):
        step = refine(mesh, scheme, features=features)
        mesh, features = step.mesh, step.features
    assert features.edges == {} and features.vertices == {}  # decayed: the level-2 surface is smooth
    _assert_rows_are_steps_then_rows(cage, scheme, 2, 3, [(f, None) for f in range(len(cage.faces))])


def _assert_rows_are_steps_then_rows(cage, scheme: str, levels: int, n: int, patches) -> None:
    """Row by row (values and derivatives, exactly): each patch's rows (``(face, sub-face or None)``) equal the
    rows of the faces holding its samples after ``levels`` exact steps with the features, on the fine mesh
    with its features, taken back through the steps (derivatives by the halvings' Jacobians). A sub-face c
    of a non-quad is its level-1 child c, in the same parameters."""
    lattice = surface_scheme(scheme).lattice
    features = sharpened_features(cage.mesh, scheme, cage.features)
    steps = []
    mesh = cage.mesh
    for _ in range(levels):
        steps.append(refine(mesh, scheme, features=features))
        mesh, features = steps[-1].mesh, steps[-1].features
    for f, c in patches:
        rows = mesh_face_rows(cage.mesh, scheme, f, n, c, features=cage.features)
        for k, (i, j) in enumerate(rows.samples):
            g, a, b, jacobian = f if c is None else steps[0].children[f][c], i, j, ((1, 0), (0, 1))
            for step in steps if c is None else steps[1:]:
                child, a, b, local = lattice.child_sample(n, a, b)
                g = step.children[g][child]
                jacobian = tuple(tuple(sum(local[r][m] * jacobian[m][col] for m in range(2)) for col in range(2))
                                 for r in range(2))
            fine = mesh_face_rows(mesh, scheme, g, n, features=features, only={(a, b)})
            r = fine.samples.index((a, b))
            assert {v: w for v, w in coarse_row(steps, fine.values[r]).items() if w} == rows.values[k], (f, i, j)
            if fine.du[r] is None:
                assert rows.du[k] is None
                continue
            du, dv = coarse_row(steps, fine.du[r]), coarse_row(steps, fine.dv[r])
            want_du = {v: jacobian[0][0] * du.get(v, 0) + jacobian[1][0] * dv.get(v, 0) for v in set(du) | set(dv)}
            want_dv = {v: jacobian[0][1] * du.get(v, 0) + jacobian[1][1] * dv.get(v, 0) for v in set(du) | set(dv)}
            assert {v: w for v, w in want_du.items() if w} == rows.du[k], (f, i, j)
            assert {v: w for v, w in want_dv.items() if w} == rows.dv[k], (f, i, j)


def test_smooth_triangles_are_one_exact_step_with_their_weights_then_quads():
    """``t smoothtriangles smooth``: every sub-face's rows (values, derivatives) are one exact step with
    TRI_SUB_SMOOTH's 47/100 face weights, then the all-quad level-1 mesh's rows; and they are not the
    rows of Catmull-Clark's own weights on triangles (the option changes the surface)."""
    cage = load_cage(SHAPES / "catmark_smoothtris1.obj")
    assert all(len(face) == 3 for face in cage.faces)
    patches = [(f, c) for f in (0, 1, 40, 79) for c in range(3)]  # side triangles of both kinds, the caps'
    _assert_rows_are_steps_then_rows(cage, "catmull-clark", 1, 3, patches)
    plain = cage.without_features()
    for f, c in patches:
        smooth = mesh_face_rows(cage.mesh, "catmull-clark", f, 3, c, features=cage.features)
        catmark = mesh_face_rows(plain.mesh, "catmull-clark", f, 3, c, features=plain.features)
        assert smooth.values[0] != catmark.values[0], (f, c)  # the cage vertex's limit moves with the weights
    assert any(w.denominator % 5 == 0 for w in smooth.values[0].values())  # 47/100 reaches the rows


def test_valence_2_vertices_are_exact_through_refinement():
    """At smooth interior vertices of 2 faces (the K = 2 tables): each face's rows there equal two exact
    steps then the level-2 rows (values and derivatives, at n = 3: residue cycles), and the limit at the
    vertex is the textbook mask K/(K+5), 4/(K(K+5)), 1/(K(K+5)) = 2/7, 2/7, 1/14 (its derivatives undefined)."""
    cage = load_cage(SHAPES / "catmark_val2_interior.obj")
    mesh = cage.mesh
    two = [v for v in range(mesh.num_vertices) if len(mesh.vertex_faces[v]) == 2 and v not in mesh.boundary_vertices
           and all(len(mesh.faces[f]) == 4 for f in mesh.vertex_faces[v]) and not cage.features.vertex(v)
           and not any(cage.features.edge(*mesh.edges[e]) for e in mesh.vertex_edges[v])]
    assert len(two) >= 3
    for v in two:
        ring = mesh.ring(v)
        want = {v: Fraction(2, 7), **{w: Fraction(2, 7) for w in ring.neighbours}}
        want.update({mesh.next_in_face(f, v, 2): Fraction(1, 14) for f in ring.faces})
        for f in mesh.vertex_faces[v]:
            rows = mesh_face_rows(mesh, "catmull-clark", f, 3, features=cage.features)
            corner = mesh.faces[f].index(v)
            k = rows.samples.index(((0, 0), (3, 0), (3, 3), (0, 3))[corner])
            assert rows.values[k] == want and rows.du[k] is None
    patches = [(f, None) for v in two[:2] for f in mesh.vertex_faces[v]]
    _assert_rows_are_steps_then_rows(cage, "catmull-clark", 2, 3, patches)
    # The same vertices as infinitely sharp corners (a corner disk of 2 faces) and as semi-sharp ones (3/2:
    # the corner rule, then the blend, then smooth): interpolated, then decaying to the K = 2 tables.
    for sharpness in (Fraction(10), Fraction(3, 2)):
        features = cage.features
        corners = {**features.vertices, **{v: sharpness for v in two[:2]}}
        tagged = cage.with_features(SharpFeatures(features.edges, corners, features.holes, features.options))
        _assert_rows_are_steps_then_rows(tagged, "catmull-clark", 2, 3, patches)
        rows = mesh_face_rows(mesh, "catmull-clark", patches[0][0], 3, features=tagged.features)
        corner = mesh.faces[patches[0][0]].index(two[0])
        at = rows.values[rows.samples.index(((0, 0), (3, 0), (3, 3), (0, 3))[corner])]
        assert (at == {two[0]: Fraction(1)}) == (sharpness == 10)


# Two quads on the same four vertices (a closed pillow: every vertex has two faces).
PILLOW = ([(0, 0, 0), (1, 0, 0.2), (1, 1, 0), (0, 1, 0.2)], [(0, 1, 2, 3), (0, 3, 2, 1)])


@pytest.mark.parametrize("shape, n", [("val2", 1), ("val2", 3), ("val2", "per-face"), ("pillow", 1), ("pillow", 2)])
def test_valence_2_vertices_tessellate_as_manifolds(shape, n):
    """The tessellation joins a two-faced vertex to both faces' insides (no pair of triangles glued along all
    three edges), at any resolution and with per-face resolutions (stitched patch sides); on the pillow at
    one cell per face the two faces take different diagonals."""
    cage = load_cage(SHAPES / "catmark_val2_interior.obj") if shape == "val2" else Cage.from_arrays(*PILLOW)
    levels = n if n != "per-face" else np.array([2 + f % 3 for f in range(len(cage.faces))])
    layout = surface_layout(cage, "catmull-clark", levels, progress=False)
    holes = sharpened_features(cage.mesh, "catmull-clark", cage.features).holes
    want = _surface_topology([face for f, face in enumerate(cage.faces) if f not in holes], len(cage.vertices))
    got = _surface_topology([tuple(int(v) for v in t) for t in layout.triangles], layout.num_points)
    assert got[:2] == want[:2]
    if shape == "pillow":
        return  # both faces have one face point: the limit surface covers one disk twice, without normals
    surface = Surface(cage, "catmull-clark", levels, progress=False)
    normals = np.asarray(surface.normals(jnp.asarray(cage.vertices)))
    assert np.isfinite(normals).all() and np.allclose(np.linalg.norm(normals, axis=1), 1)


LOOP_PILLOWS = SHAPES / "loop_val2_interior.obj"  # three pillows of two triangles, two of them non-manifold


def _loop_pillow_cover():
    """loop_val2_interior's manifold cover (the cage Surface evaluates) and its smooth vertices of two faces."""
    cover = load_cage(LOOP_PILLOWS).manifold_cover("loop")
    cage, mesh = cover.cage, cover.cage.mesh
    features = cage.features
    two = [v for v in range(mesh.num_vertices) if len(mesh.vertex_faces[v]) == 2 and v not in mesh.boundary_vertices
           and not features.vertex(v) and not any(features.edge(*mesh.edges[e]) for e in mesh.vertex_edges[v])]
    return cover, two


def test_loop_disk_of_two_triangles_is_the_refined_pillow():
    """The K = 2 Loop disk (two triangles around the centre: one parallel pair, the edge between its two
    neighbours once per sector) is a disk, and its one-step matrix S is, row by row and exactly, that of
    refine() on a pillow (two triangles glued along all three edges) after 3 steps, where the centre's
    neighbourhood is the disk: disk point (s, i, j) is the pillow's sample (i, j) / 2^L of face s. On the
    centre and its two neighbours S is Loop's rule with beta(2) = (5/8 - (3/8 + cos(pi)/4)^2)/2 = 39/128,
    its eigenvalues 1, 1/8, 1/64, and its left eigenvector for 1 the disk's limit mask 8/21, 13/42, 13/42
    (chi = 1/(3/(8 beta) + K))."""
    import flint

    from subdiv_jax.exact.extraordinary import ev_disk
    from subdiv_jax.exact.meshes import PolygonMesh

    disk = ev_disk("loop", 2)
    mesh = disk.mesh
    assert mesh.num_vertices - len(mesh.edges) + len(mesh.faces) == 1
    pairs = {}
    for e, pair in enumerate(mesh.edges):
        pairs.setdefault(pair, []).append(e)
    centre, r0, r1 = 0, disk.index[(0, 1, 0)], disk.index[(1, 1, 0)]
    assert [pair for pair, ids in pairs.items() if len(ids) > 1] == [(min(r0, r1), max(r0, r1))]
    # The pillow with both faces' corner 0 at vertex 0: face s runs along ray s, then ray s + 1.
    pillow = PolygonMesh.from_faces([(0, 1, 2), (0, 2, 1)])
    steps, levels = [], 3
    for _ in range(levels + 1):
        steps.append(refine(pillow if not steps else steps[-1].mesh, "loop"))

    def at(level: int, s: int, i: int, j: int) -> int:
        return dyadic_sample_vertex(steps[:level], "triangle", s, 2**level, i, j)

    coarse = {}  # level-L pillow vertex -> disk vertex
    for v, (s, i, j) in enumerate(disk.coordinates):
        assert coarse.setdefault(at(levels, s, i, j), v) == v
    assert len(coarse) == len(disk.coordinates)
    for v, (s, i, j) in enumerate(disk.coordinates):
        row = steps[levels].rows[at(levels + 1, s, i, j)]
        assert {coarse[u]: w for u, w in row.items()} == disk.step[v], disk.coordinates[v]
    beta = (Fraction(5, 8) - (Fraction(3, 8) + Fraction(-1, 4)) ** 2) / 2
    assert beta == Fraction(39, 128)
    ring = [centre, r0, r1]
    rule = {centre: {centre: 1 - 2 * beta, r0: beta, r1: beta},
            r0: {centre: Fraction(3, 8), r0: Fraction(3, 8), r1: Fraction(1, 4)},
            r1: {centre: Fraction(3, 8), r0: Fraction(1, 4), r1: Fraction(3, 8)}}
    assert {v: disk.step[v] for v in ring} == rule
    weights = [rule[v].get(u, Fraction(0)) for v in ring for u in ring]
    matrix = flint.fmpq_mat(3, 3, [flint.fmpq(w.numerator, w.denominator) for w in weights])
    x = flint.fmpq_poly([0, 1])
    assert matrix.charpoly() == (x - 1) * (x - flint.fmpq(1, 8)) * (x - flint.fmpq(1, 64))
    # l S = l: solve (S^T - I) l^T = 0 with l's centre weight 1, then normalise.
    system = matrix.transpose() - flint.fmpq_mat(3, 3, [int(a == b) for a in range(3) for b in range(3)])
    reduced = flint.fmpq_mat(2, 2, [system[r, c] for r in (1, 2) for c in (1, 2)])
    rest = reduced.solve(flint.fmpq_mat(2, 1, [-system[1, 0], -system[2, 0]]))
    left = [Fraction(1), *(Fraction(int(rest[k, 0].p), int(rest[k, 0].q)) for k in range(2))]
    total = sum(left)
    chi = 1 / (Fraction(3, 8) / beta + 2)
    assert [w / total for w in left] == [1 - 2 * chi, chi, chi] == [Fraction(8, 21), Fraction(13, 42), Fraction(13, 42)]
    assert disk.limit == dict(zip(ring, (w / total for w in left)))


def test_loop_valence_2_vertices_are_exact_through_refinement():
    """On loop_val2_interior's cover: the limit at each smooth vertex of two triangles is 8/21 there and 13/42
    at its two neighbours (derivatives undefined), and every face's rows (values, derivatives, n = 3) equal two
    exact steps then the level-2 mesh's rows (its parallel edges matched by their faces)."""
    cover, two = _loop_pillow_cover()
    mesh = cover.cage.mesh
    assert len({int(cover.origin[v]) for v in two}) == 6  # cage vertices 1, 2, 8, 9, 10 and 13 (0-based)
    for v in two:
        neighbours = {u for f in mesh.vertex_faces[v] for u in mesh.faces[f]} - {v}
        assert len(neighbours) == 2
        want = {v: Fraction(8, 21), **{u: Fraction(13, 42) for u in neighbours}}
        for f in mesh.vertex_faces[v]:
            rows = mesh_face_rows(mesh, "loop", f, 3, features=cover.cage.features)
            k = rows.samples.index(((0, 0), (3, 0), (0, 3))[mesh.faces[f].index(v)])
            assert rows.values[k] == want and rows.du[k] is None
    _assert_rows_are_steps_then_rows(cover.cage, "loop", 2, 3, [(f, None) for f in range(len(mesh.faces))])


def test_loop_pillows_dyadic_samples_are_refinement_then_limit_masks():
    """At n = 4 each sample of loop_val2_interior's cover is 2 exact steps and the limit mask at its fine
    vertex (smooth of valence 2 or 6 beside parallel edges, corner, crease; darts skipped)."""
    cover, _ = _loop_pillow_cover()
    cage = cover.cage
    features = sharpened_features(cage.mesh, "loop", cage.features)
    steps, mesh = [], cage.mesh
    for _ in range(2):
        steps.append(refine(mesh, "loop", features=features))
        mesh, features = steps[-1].mesh, steps[-1].features
    assert mesh.has_edge_instances
    checked = 0
    for f in range(len(cage.faces)):
        rows = mesh_face_rows(cage.mesh, "loop", f, 4, features=cage.features)
        for (i, j), got in zip(rows.samples, rows.values):
            row = sharp_limit_stencil("loop", mesh, features, dyadic_sample_vertex(steps, "triangle", f, 4, i, j))
            if row is not None:
                assert {v: w for v, w in coarse_row(steps, row).items() if w} == got, (f, i, j)
                checked += 1
    assert checked > 0.9 * 15 * len(cage.faces)


@pytest.mark.parametrize("n", [1, 3, 4, "per-face"])
def test_loop_pillows_tessellate_as_the_cages_complex(n):
    """Triangles of loop_val2_interior form the cage's complex: its Euler characteristic, n triangle edges of
    one triangle per boundary edge and of four per the edge of four faces, every other edge in two
    triangles, each directed edge once but along the edge of four faces (two of each winding there), and
    from n = 3 no two triangles on the same three points. (At n = 2 a pillow's faces have samples on their
    shared sides only, so their triangles coincide.)"""
    cage = load_cage(LOOP_PILLOWS)
    levels = n if n != "per-face" else np.array([3 + f % 2 for f in range(len(cage.faces))])
    layout = surface_layout(cage, "loop", levels, progress=False)
    triangles = [tuple(int(v) for v in t) for t in layout.triangles]
    directed, undirected, cage_edges = {}, {}, {}
    for t in triangles:
        for a, b in zip(t, t[1:] + t[:1]):
            directed[(a, b)] = directed.get((a, b), 0) + 1
            undirected[frozenset((a, b))] = undirected.get(frozenset((a, b)), 0) + 1
    for face in cage.faces:
        for a, b in zip(face, face[1:] + face[:1]):
            cage_edges[frozenset((a, b))] = cage_edges.get(frozenset((a, b)), 0) + 1
    used = {v for face in cage.faces for v in face}
    assert layout.num_points - len(undirected) + len(triangles) == len(used) - len(cage_edges) + len(cage.faces)
    counts = list(undirected.values())
    assert set(counts) == {1, 2, 4} and sorted(cage_edges.values()).count(4) == 1
    if n != "per-face":
        assert counts.count(4) == n and counts.count(1) == n * list(cage_edges.values()).count(1)
    along = {v for e, count in undirected.items() if count == 4 for v in e}
    assert all(count == 1 or (count == 2 and set(pair) <= along) for pair, count in directed.items())
    if n != 1:  # at n = 1 the pillows are the cage's own faces
        assert len({frozenset(t) for t in triangles}) == len(triangles)


def test_loop_pillow_points_have_gradients(x64):
    """Surface on loop_val2_interior: points linear in the control points (forward and reverse), and the
    floats are the exact rows over the cover's vertices, rounded."""
    cage = load_cage(LOOP_PILLOWS)
    surface = Surface(cage, "loop", 3, progress=False)
    control = jnp.asarray(np.random.default_rng(2).normal(size=(len(cage.vertices), 3)))
    check_grads(surface.points, (control,), order=1, modes=("fwd", "rev"))
    cover = cage.manifold_cover("loop")
    layout = surface.layout
    got = np.asarray(surface.sample_values(control))
    on_cover = np.asarray(control)[cover.origin]
    rows = {}
    for s, (p, (i, j)) in enumerate(zip(layout.sample_patch, layout.sample_ij)):
        f = int(layout.patch_face[p])
        if f not in rows:
            exact = mesh_face_rows(cover.cage.mesh, "loop", f, 3, features=cover.cage.features)
            rows[f] = dict(zip(exact.samples, exact.values))
        want = sum(float(w) * on_cover[v] for v, w in rows[f][(int(i), int(j))].items())
        np.testing.assert_allclose(got[s], want, rtol=0, atol=1e-12)


def test_loop_pillow_beside_a_creased_cage_is_refined_in_parts():
    """A pillow beside loop_cube_creases0 (semi-sharp creases: several levels, refined around the faces that
    need it, parts of levels with parallel edges among them): every face's rows are those of its component
    alone, and two exact steps then the level-2 rows."""
    from subdiv_jax.topology.patches import _hierarchy

    base = load_cage(SHAPES / "loop_cube_creases0.obj")
    count, size = len(base.vertices), len(base.faces)
    pillow = [(0, 1, 2), (1, 0, 2)]
    alone = Cage.from_arrays([(5, 0, 0), (6, 0, 0.1), (5.5, 0.2, 0.8)], pillow)
    faces = list(base.faces) + [tuple(count + v for v in face) for face in pillow]
    cage = Cage.from_arrays(np.vstack([base.vertices, alone.vertices]), faces, features=base.features)
    for f in range(len(cage.faces)):
        rows = mesh_face_rows(cage.mesh, "loop", f, 5, features=cage.features)
        own, shift = (base, 0) if f < size else (alone, count)
        want = mesh_face_rows(own.mesh, "loop", f if f < size else f - size, 5, features=own.features)
        assert [{v - shift: w for v, w in row.items()} for row in rows.values] == list(want.values), f
        assert [None if row is None else {v - shift: w for v, w in row.items()} for row in rows.du] == list(want.du)
    steps = _hierarchy(cage.mesh, surface_scheme("loop"), cage.features).steps
    assert any(step.local is not None and step.coarse.has_edge_instances for step in steps)
    _assert_rows_are_steps_then_rows(cage, "loop", 2, 3, [(f, None) for f in (0, size, size + 1)])


def test_parallel_edges_are_crossed_by_their_face_sides():
    """One Loop step of a pillow: each inner edge of a triangle is its own edge beside a parallel one with the
    same ends; ``face_beyond`` crosses each side to the other face of that side's edge (never to the faces of
    the parallel edge), ``face_of`` names a face by its cycle in any rotation, and the mesh is closed."""
    from subdiv_jax.exact.meshes import PolygonMesh

    fine = refine(PolygonMesh.from_faces([(0, 1, 2), (1, 0, 2)]), "loop").mesh
    assert fine.has_edge_instances and not fine.boundary_vertices
    with pytest.raises(ValueError, match="directed edge"):
        fine.face_across(3, 4)
    parallel = [pair for pair in set(fine.edges) if len(fine.edges_between(*pair)) == 2]
    assert len(parallel) == 3  # the three inner edges of each coarse face
    for f, face in enumerate(fine.faces):
        assert fine.face_of(face[1:] + face[:1]) == f
        sides = fine.side_edges(f)
        for c in range(3):
            a, b = face[c], face[(c + 1) % 3]
            g = fine.face_beyond(f, a, b)
            other = fine.faces[g]
            d = next(d for d in range(3) if (other[d], other[(d + 1) % 3]) == (b, a))
            assert fine.side_edges(g)[(b, a)] == sides[(a, b)] == fine.face_edges[f][c]
            assert fine.face_beyond(g, b, a) == f and fine.face_edges[g][d] == sides[(a, b)]
