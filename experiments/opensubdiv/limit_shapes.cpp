// OpenSubdiv side of experiments/opensubdiv_shapes.py: limit samples of one
// shape with two of OpenSubdiv's evaluators.
//
//   limit_shapes SHAPE.txt N OUT.bin [PATCH-OPTIONS [LEVEL]]
//
// SHAPE.txt is the simple text form that opensubdiv_shapes.py writes (tags
// already parsed and mapped to options as OpenSubdiv's regression code does):
//
//   scheme bilinear|catmark|loop
//   boundary none|edge-only|edge-and-corner
//   creasing uniform|chaikin
//   triangles catmark|smooth
//   vertices V      then V lines "x y z"
//   faces F         then F lines "k v0 .. v(k-1)"
//   creases C       then C lines "a b sharpness"
//   corners K       then K lines "v sharpness"
//   holes H         then H lines "f"
//
// Samples: for every face f and every Ptex face of f (one for a quad, or a
// triangle in Loop; k quad sub-faces c = 0..k-1 for a k-gon otherwise, Ptex
// ids PtexIndices::GetFaceId(f) + c), (u, v) = (i/N, j/N), 0 <= i, j <= N
// (i + j <= N on triangles), j outer, i inner. Each sample is evaluated with
//   (a) a Far::PatchTable from adaptive refinement at level 10 with
//       useInfSharpPatch (patches in double precision, Gregory end caps),
//       PatchMap::FindPatch on the Ptex face, PatchTable::EvaluateBasis;
//       generateLegacySharpCornerPatches false unless PATCH-OPTIONS has
//       "legacy-corners" (OpenSubdiv's default, true, makes smooth boundary
//       corners sharp-corner patches: off by up to 3e-7 of the diagonal from
//       Bfr at edge-only boundary corners); PATCH-OPTIONS "no-inf-sharp"
//       gives OpenSubdiv's default useInfSharpPatch = false (for comparison;
//       PATCH-OPTIONS is a comma-separated list, "default" for none);
//   (b) Bfr::RefinerSurfaceFactory / Bfr::Surface<double>, approximation
//       levels 10 (smooth and sharp), sub-face (u, v) mapped with
//       Parameterization::ConvertNormalizedSubFaceToCoord and its
//       derivatives scaled by 1/2 (normalised sub-face = Ptex coordinates).
// Derivatives are per unit of the Ptex face's (u, v) in both: on sub-faces
// both evaluators natively give them per unit of the whole face's
// parameterisation (half a unit per sub-face), so both are halved there.
// OUT.bin: S int32 records (face, subface or -1, i, j), then S x 18 doubles
// (P, du, dv of (a), then of (b)); NaN where an evaluator has no limit
// surface there (hole faces, faces that boundary "none" drops). One JSON line
// on stdout with counts and times.
//
// With LEVEL > 0, an oracle for the points where the two disagree: uniform
// refinement to LEVEL and PrimvarRefiner::Limit of every vertex of that level
// (exact limit points, once LEVEL exceeds every semi-sharp sharpness),
// written as doubles (count x 3) to OUT.bin.limit. A sample at a Ptex face's
// corner is the limit of one of them.
#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/primvarRefiner.h>
#include <opensubdiv/far/patchTableFactory.h>
#include <opensubdiv/far/patchMap.h>
#include <opensubdiv/far/ptexIndices.h>
#include <opensubdiv/bfr/refinerSurfaceFactory.h>
#include <opensubdiv/bfr/surface.h>

#include "shape.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <memory>
#include <string>
#include <vector>

using namespace OpenSubdiv;

struct Sample { int face, subface, i, j, ptex; };

static double seconds_since(std::chrono::steady_clock::time_point start) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

int main(int argc, char ** argv) {
    if (argc < 4) { std::fprintf(stderr, "usage: limit_shapes SHAPE.txt N OUT.bin [default|legacy-corners,no-inf-sharp [LEVEL]]\n"); return 2; }
    Shape shape = read_shape(argv[1]);
    int n = std::atoi(argv[2]);
    std::string flags = argc > 4 ? argv[4] : "default";
    bool legacyCorners = flags.find("legacy-corners") != std::string::npos;
    bool infSharp = flags.find("no-inf-sharp") == std::string::npos;
    bool loop = shape.scheme == Sdc::SCHEME_LOOP;
    const double nan = std::numeric_limits<double>::quiet_NaN();

    // The samples, in the order of the output.
    std::unique_ptr<Far::TopologyRefiner> base(make_refiner(shape));
    Far::PtexIndices ptex(*base);
    std::vector<Sample> samples;
    for (int f = 0, offset = 0; f < (int)shape.sizes.size(); offset += shape.sizes[f], ++f) {
        int k = shape.sizes[f];
        bool regular = loop ? k == 3 : k == 4;
        int subfaces = regular ? 1 : k;
        for (int c = 0; c < subfaces; ++c)
            for (int j = 0; j <= n; ++j)
                for (int i = 0; i <= n; ++i)
                    if (!(loop && i + j > n))
                        samples.push_back({f, regular ? -1 : c, i, j, ptex.GetFaceId(f) + c});
    }
    std::vector<double> values(samples.size() * 18, nan);

    // (a) PatchTable, adaptive refinement at level 10, infinitely sharp patches, double precision.
    auto start = std::chrono::steady_clock::now();
    std::unique_ptr<Far::TopologyRefiner> refiner(make_refiner(shape));
    Far::PatchTableFactory::Options patchOptions(10);
    patchOptions.useInfSharpPatch = infSharp;
    patchOptions.generateLegacySharpCornerPatches = legacyCorners;
    patchOptions.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_GREGORY_BASIS);
    patchOptions.SetPatchPrecision<double>();
    refiner->RefineAdaptive(patchOptions.GetRefineAdaptiveOptions());
    std::unique_ptr<Far::PatchTable const> table(Far::PatchTableFactory::Create(*refiner, patchOptions));
    Far::PatchMap patchMap(*table);
    int refined = refiner->GetNumVerticesTotal(), local = table->GetNumLocalPoints();
    std::vector<Point> points(refined + local);
    std::copy(shape.vertices.begin(), shape.vertices.end(), points.begin());
    Far::PrimvarRefinerReal<double> primvar(*refiner);
    Point * source = points.data();
    for (int level = 1; level <= refiner->GetMaxLevel(); ++level) {
        Point * destination = source + refiner->GetLevel(level - 1).GetNumVertices();
        primvar.Interpolate(level, source, destination);
        source = destination;
    }
    if (local) table->GetLocalPointStencilTable<double>()->UpdateValues(points.data(), points.data() + refined);
    double patchSetup = seconds_since(start);
    start = std::chrono::steady_clock::now();
    long patchMissing = 0;
    double wP[32], wDu[32], wDv[32];
    for (size_t s = 0; s < samples.size(); ++s) {
        double u = double(samples[s].i) / n, v = double(samples[s].j) / n;
        Far::PatchTable::PatchHandle const * handle = patchMap.FindPatch(samples[s].ptex, u, v);
        if (!handle) { ++patchMissing; continue; }
        table->EvaluateBasis(*handle, u, v, wP, wDu, wDv);
        Far::ConstIndexArray cvs = table->GetPatchVertices(*handle);
        double * out = &values[s * 18];
        for (int d = 0; d < 9; ++d) out[d] = 0;
        for (int c = 0; c < cvs.size(); ++c)
            for (int d = 0; d < 3; ++d) {
                double x = points[cvs[c]].x[d];
                out[d] += wP[c] * x; out[3 + d] += wDu[c] * x; out[6 + d] += wDv[c] * x;
            }
        // On a non-quad's sub-faces EvaluatePatchBasis (far/patchBasis.cpp) scales derivatives by
        // 2^depth while PatchParam::Normalize maps the Ptex (u, v) with 2^(depth - 1) (NonQuadRoot):
        // its du, dv are per unit of the whole face's tile, twice those per Ptex unit.
        if (samples[s].subface >= 0)
            for (int d = 3; d < 9; ++d) out[d] *= 0.5;
    }
    double patchEvaluate = seconds_since(start);

    // (b) Bfr on the unrefined topology, approximation levels 10.
    start = std::chrono::steady_clock::now();
    Bfr::SurfaceFactory::Options bfrOptions;
    bfrOptions.SetApproxLevelSmooth(10);
    bfrOptions.SetApproxLevelSharp(10);
    Bfr::RefinerSurfaceFactory<> factory(*base, bfrOptions);
    Bfr::Surface<double> surface;
    std::vector<double> patchPoints;
    long bfrNoLimit = 0, irregularFaces = 0;
    int current = -1;
    bool valid = false;
    for (size_t s = 0; s < samples.size(); ++s) {
        if (samples[s].face != current) {
            current = samples[s].face;
            valid = factory.InitVertexSurface(current, &surface);
            if (valid) {
                irregularFaces += !surface.IsRegular();
                patchPoints.resize(3 * surface.GetNumPatchPoints());
                surface.PreparePatchPoints(&shape.vertices[0].x[0], 3, patchPoints.data(), 3);
            }
        }
        if (!valid) { ++bfrNoLimit; continue; }
        double uv[2] = {double(samples[s].i) / n, double(samples[s].j) / n}, scale = 1;
        Bfr::Parameterization param = surface.GetParameterization();
        if (param.HasSubFaces()) {
            param.ConvertNormalizedSubFaceToCoord(samples[s].subface, uv, uv);
            scale = 0.5;
        }
        double * out = &values[s * 18 + 9];
        surface.Evaluate(uv, patchPoints.data(), 3, out, out + 3, out + 6);
        for (int d = 3; d < 9; ++d) out[d] *= scale;
    }
    double bfrSeconds = seconds_since(start);

    std::FILE * file = std::fopen(argv[3], "wb");
    if (!file) fail(std::string("cannot write ") + argv[3]);
    for (Sample const & s : samples) {
        int record[4] = {s.face, s.subface, s.i, s.j};
        std::fwrite(record, sizeof(int), 4, file);
    }
    std::fwrite(values.data(), sizeof(double), values.size(), file);
    std::fclose(file);

    int oracleLevel = argc > 5 ? std::atoi(argv[5]) : 0;
    if (oracleLevel > 0) {
        std::unique_ptr<Far::TopologyRefiner> uniform(make_refiner(shape));
        Far::TopologyRefiner::UniformOptions uniformOptions(oracleLevel);
        uniformOptions.fullTopologyInLastLevel = true;
        uniform->RefineUniform(uniformOptions);
        std::vector<Point> all(uniform->GetNumVerticesTotal());
        std::copy(shape.vertices.begin(), shape.vertices.end(), all.begin());
        Far::PrimvarRefinerReal<double> uniformPrimvar(*uniform);
        Point * from = all.data();
        for (int level = 1; level <= oracleLevel; ++level) {
            Point * to = from + uniform->GetLevel(level - 1).GetNumVertices();
            uniformPrimvar.Interpolate(level, from, to);
            from = to;
        }
        std::vector<Point> limit(uniform->GetLevel(oracleLevel).GetNumVertices());
        Point * limitPoints = limit.data();
        uniformPrimvar.Limit(from, limitPoints);
        std::FILE * oracle = std::fopen((std::string(argv[3]) + ".limit").c_str(), "wb");
        if (!oracle) fail("cannot write the oracle file");
        std::fwrite(limit.data(), sizeof(Point), limit.size(), oracle);
        std::fclose(oracle);
    }
    std::printf("{\"samples\": %zu, \"ptex_faces\": %d, \"refined_vertices\": %d, \"local_points\": %d, "
                "\"patches\": %d, \"max_level\": %d, \"patch_missing\": %ld, \"bfr_no_limit\": %ld, "
                "\"bfr_irregular_faces\": %ld, \"legacy_corners\": %s, \"inf_sharp_patch\": %s, "
                "\"patch_setup_seconds\": %.6g, \"patch_evaluate_seconds\": %.6g, \"bfr_seconds\": %.6g}\n",
                samples.size(), ptex.GetNumFaces(), refined, local, table->GetNumPatchesTotal(),
                refiner->GetMaxLevel(), patchMissing, bfrNoLimit, irregularFaces, legacyCorners ? "true" : "false", infSharp ? "true" : "false",
                patchSetup, patchEvaluate, bfrSeconds);
    return 0;
}
