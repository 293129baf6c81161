// Refine a triangle mesh with OpenMesh's ModifiedButterflyT (Debian's libopenmesh-dev), for
// tests/test_refinement_boundary_interpolatory.py: OpenMesh is the oracle of our Butterfly
// boundary rules (rules/butterfly.py).
//
// stdin:  levels, then the vertex count and "x y z" lines, then the face count and "3 a b c" lines.
// stdout: for each level, "level L V" and V lines "x y z" (OpenMesh's vertex order, float64).
#include <OpenMesh/Core/Mesh/TriMesh_ArrayKernelT.hh>
#include <OpenMesh/Tools/Subdivider/Uniform/ModifiedButterFlyT.hh>

#include <cstdio>
#include <iostream>
#include <vector>

struct Traits : public OpenMesh::DefaultTraits {
    typedef OpenMesh::Vec3d Point;
};
typedef OpenMesh::TriMesh_ArrayKernelT<Traits> Mesh;

int main() {
    int levels, nv, nf;
    std::cin >> levels >> nv;
    Mesh mesh;
    std::vector<Mesh::VertexHandle> handles;
    for (int i = 0; i < nv; ++i) {
        double x, y, z;
        std::cin >> x >> y >> z;
        handles.push_back(mesh.add_vertex(Mesh::Point(x, y, z)));
    }
    std::cin >> nf;
    for (int f = 0; f < nf; ++f) {
        int k;
        std::cin >> k;
        std::vector<Mesh::VertexHandle> face(k);
        for (int c = 0; c < k; ++c) {
            int v;
            std::cin >> v;
            face[c] = handles[v];
        }
        if (!mesh.add_face(face).is_valid()) {
            std::fprintf(stderr, "OpenMesh refused face %d\n", f);
            return 2;
        }
    }
    OpenMesh::Subdivider::Uniform::ModifiedButterflyT<Mesh> butterfly;
    butterfly.attach(mesh);
    for (int level = 1; level <= levels; ++level) {
        butterfly(1);
        std::printf("level %d %zu\n", level, mesh.n_vertices());
        for (auto v : mesh.vertices()) {
            const Mesh::Point &p = mesh.point(v);
            std::printf("%.17g %.17g %.17g\n", p[0], p[1], p[2]);
        }
    }
    butterfly.detach();
    return 0;
}
