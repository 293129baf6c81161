// Uniform refinement with OpenSubdiv's Far (the library itself), for tests/test_refinement_sharp.py.
// stdin:  scheme boundary creasing triangles levels   (Sdc enum values: scheme 0 bilinear 1 catmark 2 loop)
//         nverts, then x y z lines; nfaces, then "k v0 .. vk-1" lines; ncreases, then "a b s";
//         ncorners, then "v s"; nholes, then face indices.
// stdout: per level "level L nverts nfaces", the positions (%.17g), then "k v0 .. vk-1 hole" per face.
#include <opensubdiv/far/primvarRefiner.h>
#include <opensubdiv/far/topologyDescriptor.h>

#include <cstdio>
#include <vector>

using namespace OpenSubdiv;

struct Point {
    double p[3];
    void Clear() { p[0] = p[1] = p[2] = 0.0; }
    void AddWithWeight(Point const &src, double w) {
        for (int i = 0; i < 3; ++i) p[i] += w * src.p[i];
    }
};

int main() {
    int scheme, boundary, creasing, triangles, levels;
    if (std::scanf("%d %d %d %d %d", &scheme, &boundary, &creasing, &triangles, &levels) != 5) return 1;
    int nv, nf, nc, nk, nh;
    std::scanf("%d", &nv);
    std::vector<Point> points(nv);
    for (auto &q : points) std::scanf("%lf %lf %lf", &q.p[0], &q.p[1], &q.p[2]);
    std::scanf("%d", &nf);
    std::vector<int> sizes(nf), indices;
    for (int f = 0; f < nf; ++f) {
        std::scanf("%d", &sizes[f]);
        for (int i = 0; i < sizes[f]; ++i) { int v; std::scanf("%d", &v); indices.push_back(v); }
    }
    std::scanf("%d", &nc);
    std::vector<int> creasePairs(2 * nc); std::vector<float> creaseWeights(nc);
    for (int i = 0; i < nc; ++i) std::scanf("%d %d %f", &creasePairs[2 * i], &creasePairs[2 * i + 1], &creaseWeights[i]);
    std::scanf("%d", &nk);
    std::vector<int> corners(nk); std::vector<float> cornerWeights(nk);
    for (int i = 0; i < nk; ++i) std::scanf("%d %f", &corners[i], &cornerWeights[i]);
    std::scanf("%d", &nh);
    std::vector<int> holes(nh);
    for (int i = 0; i < nh; ++i) std::scanf("%d", &holes[i]);

    typedef Far::TopologyDescriptor Descriptor;
    Descriptor desc;
    desc.numVertices = nv;
    desc.numFaces = nf;
    desc.numVertsPerFace = sizes.data();
    desc.vertIndicesPerFace = indices.data();
    desc.numCreases = nc;
    desc.creaseVertexIndexPairs = creasePairs.data();
    desc.creaseWeights = creaseWeights.data();
    desc.numCorners = nk;
    desc.cornerVertexIndices = corners.data();
    desc.cornerWeights = cornerWeights.data();
    desc.numHoles = nh;
    desc.holeIndices = holes.data();

    Sdc::Options options;
    options.SetVtxBoundaryInterpolation((Sdc::Options::VtxBoundaryInterpolation)boundary);
    options.SetCreasingMethod((Sdc::Options::CreasingMethod)creasing);
    options.SetTriangleSubdivision((Sdc::Options::TriangleSubdivision)triangles);
    Far::TopologyRefiner *refiner = Far::TopologyRefinerFactory<Descriptor>::Create(
        desc, Far::TopologyRefinerFactory<Descriptor>::Options((Sdc::SchemeType)scheme, options));
    if (!refiner) return 2;
    Far::TopologyRefiner::UniformOptions uniform(levels);
    uniform.fullTopologyInLastLevel = true;
    refiner->RefineUniform(uniform);

    std::vector<Point> all(refiner->GetNumVerticesTotal());
    for (int i = 0; i < nv; ++i) all[i] = points[i];
    Point *src = all.data();
    Far::PrimvarRefinerReal<double> primvar(*refiner);
    for (int level = 1; level <= levels; ++level) {
        Point *dst = src + refiner->GetLevel(level - 1).GetNumVertices();
        primvar.Interpolate(level, src, dst);
        Far::TopologyLevel const &child = refiner->GetLevel(level);
        std::printf("level %d %d %d\n", level, child.GetNumVertices(), child.GetNumFaces());
        for (int v = 0; v < child.GetNumVertices(); ++v)
            std::printf("%.17g %.17g %.17g\n", dst[v].p[0], dst[v].p[1], dst[v].p[2]);
        for (int f = 0; f < child.GetNumFaces(); ++f) {
            Far::ConstIndexArray fv = child.GetFaceVertices(f);
            std::printf("%d", fv.size());
            for (int i = 0; i < fv.size(); ++i) std::printf(" %d", fv[i]);
            std::printf(" %d\n", (int)child.IsFaceHole(f));
        }
        src = dst;
    }
    delete refiner;
    return 0;
}
