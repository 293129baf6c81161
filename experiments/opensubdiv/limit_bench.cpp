// OpenSubdiv peer for experiments/bench_surface.py: limit stencils at the same samples.
//
//   limit_bench CAGE.obj SCHEME(catmark|loop) N REPEATS
//
// Reads v/f records, builds a Far::TopologyRefiner (adaptive, isolation 4),
// limit stencils at every ptex face's (i/N, j/N) samples (i + j <= N for
// triangles), then times applying them (positions and du/dv, double, one
// thread). Prints one JSON line (with the build's wall and CPU seconds, the stencil table's MiB
// and the process's peak resident MiB).
#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/stencilTableFactory.h>
#include <opensubdiv/far/ptexIndices.h>

#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

using namespace OpenSubdiv;

struct Point {
    double x[3];
    void Clear(void * = 0) { x[0] = x[1] = x[2] = 0; }
    void AddWithWeight(Point const & p, float w) { x[0] += w * p.x[0]; x[1] += w * p.x[1]; x[2] += w * p.x[2]; }
};

int main(int argc, char ** argv) {
    if (argc < 5) { std::fprintf(stderr, "usage: limit_bench CAGE.obj catmark|loop N REPEATS\n"); return 2; }
    std::ifstream in(argv[1]);
    std::vector<Point> vertices;
    std::vector<int> sizes, indices;
    std::string line;
    while (std::getline(in, line)) {
        std::istringstream words(line);
        std::string tag;
        words >> tag;
        if (tag == "v") { Point p; words >> p.x[0] >> p.x[1] >> p.x[2]; vertices.push_back(p); }
        else if (tag == "f") {
            std::string token; int count = 0;
            while (words >> token) { indices.push_back(std::stoi(token.substr(0, token.find('/'))) - 1); ++count; }
            sizes.push_back(count);
        }
    }
    bool loop = std::string(argv[2]) == "loop";
    int n = std::atoi(argv[3]), repeats = std::atoi(argv[4]);
    Sdc::Options options;
    options.SetVtxBoundaryInterpolation(Sdc::Options::VTX_BOUNDARY_EDGE_ONLY);
    Far::TopologyDescriptor desc;
    desc.numVertices = (int)vertices.size();
    desc.numFaces = (int)sizes.size();
    desc.numVertsPerFace = sizes.data();
    desc.vertIndicesPerFace = indices.data();
    typedef Far::TopologyRefinerFactory<Far::TopologyDescriptor> Factory;
    Far::TopologyRefiner * refiner = Factory::Create(desc,
        Factory::Options(loop ? Sdc::SCHEME_LOOP : Sdc::SCHEME_CATMARK, options));
    auto build_start = std::chrono::steady_clock::now();
    std::clock_t build_clock = std::clock();
    refiner->RefineAdaptive(Far::TopologyRefiner::AdaptiveOptions(4));
    Far::PtexIndices ptex(*refiner);
    int faces = ptex.GetNumFaces();
    std::vector<float> s, t;
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i)
            if (!loop || i + j <= n) { s.push_back(float(i) / n); t.push_back(float(j) / n); }
    std::vector<Far::LimitStencilTableFactory::LocationArray> locations(faces);
    for (int f = 0; f < faces; ++f) {
        locations[f].ptexIdx = f;
        locations[f].numLocations = (int)s.size();
        locations[f].s = s.data();
        locations[f].t = t.data();
    }
    Far::LimitStencilTable const * table = Far::LimitStencilTableFactory::Create(*refiner, locations);
    double build = std::chrono::duration<double>(std::chrono::steady_clock::now() - build_start).count();
    double build_cpu = double(std::clock() - build_clock) / CLOCKS_PER_SEC;
    // The stencil table's arrays: sizes, offsets, control indices, and weights for points, du and dv.
    size_t stencil_bytes = sizeof(int) * (table->GetSizes().size() + table->GetOffsets().size() + table->GetControlIndices().size())
        + sizeof(float) * (table->GetWeights().size() + table->GetDuWeights().size() + table->GetDvWeights().size());
    struct rusage usage;
    getrusage(RUSAGE_SELF, &usage);
    int samples = table->GetNumStencils();
    std::vector<Point> position(samples), du(samples), dv(samples);
    std::vector<double> times;
    for (int r = 0; r < repeats; ++r) {
        auto start = std::chrono::steady_clock::now();
        table->UpdateValues(vertices.data(), position.data());
        table->UpdateDerivs(vertices.data(), du.data(), dv.data());
        times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    }
    std::sort(times.begin(), times.end());
    double median = times[times.size() / 2];
    long triangles = (long)faces * (loop ? (long)n * n : 2L * n * n);
    std::printf("{\"peer\": \"opensubdiv-3.5-limit-stencils\", \"faces\": %d, \"n\": %d, \"samples\": %d, "
                "\"median_seconds\": %.6g, \"triangles_per_second\": %.6g, \"build_seconds\": %.3g, "
                "\"build_cpu_seconds\": %.3g, \"stencil_mib\": %.6g, \"peak_rss_mib\": %.6g}\n",
                faces, n, samples, median, triangles / median, build, build_cpu, stencil_bytes / 1048576.0, usage.ru_maxrss / 1024.0);
    return 0;
}
