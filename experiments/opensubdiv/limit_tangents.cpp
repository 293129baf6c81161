// OpenSubdiv side of experiments/side_normals.py --opensubdiv: limit tangents with Sdc's masks.
//
//   limit_tangents SHAPE.txt OUT.bin
//
// SHAPE.txt as for limit_shapes. One uniform refinement step (PrimvarRefiner::Limit needs a refined
// level), then PrimvarRefiner::Limit with tangents at every level-1 vertex: its limit position and
// the two limit tangents of Sdc's limit masks (smooth, crease, corner; at a crease vertex one
// sector's). OUT.bin: V1 x 9 doubles (position, tangent 1, tangent 2). A cage vertex's limit is its
// child vertex's, found by position.
#include "shape.h"

#include <memory>

int main(int argc, char ** argv) {
    if (argc < 3) { std::fprintf(stderr, "usage: limit_tangents SHAPE.txt OUT.bin\n"); return 2; }
    Shape shape = read_shape(argv[1]);
    std::unique_ptr<Far::TopologyRefiner> refiner(make_refiner(shape));
    Far::TopologyRefiner::UniformOptions options(1);
    options.fullTopologyInLastLevel = true;
    refiner->RefineUniform(options);
    int coarse = refiner->GetLevel(0).GetNumVertices(), fine = refiner->GetLevel(1).GetNumVertices();
    std::vector<Point> all(coarse + fine), position(fine), first(fine), second(fine);
    std::copy(shape.vertices.begin(), shape.vertices.end(), all.begin());
    Far::PrimvarRefinerReal<double> primvar(*refiner);
    Point * source = all.data(), * refined = source + coarse;
    primvar.Interpolate(1, source, refined);
    Point * p = position.data(), * t1 = first.data(), * t2 = second.data();
    primvar.Limit(refined, p, t1, t2);
    std::FILE * file = std::fopen(argv[2], "wb");
    if (!file) fail(std::string("cannot write ") + argv[2]);
    for (int v = 0; v < fine; ++v) {
        std::fwrite(&position[v], sizeof(Point), 1, file);
        std::fwrite(&first[v], sizeof(Point), 1, file);
        std::fwrite(&second[v], sizeof(Point), 1, file);
    }
    std::fclose(file);
    return 0;
}
