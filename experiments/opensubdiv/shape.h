// What the OpenSubdiv peers share: the shape text form that experiments/opensubdiv_shapes.py writes
// (see limit_shapes.cpp for its lines), read into a Far::TopologyRefiner.
#pragma once

#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/primvarRefiner.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

using namespace OpenSubdiv;

struct Point {
    double x[3];
    void Clear(void * = 0) { x[0] = x[1] = x[2] = 0; }
    void AddWithWeight(Point const & p, double w) { x[0] += w * p.x[0]; x[1] += w * p.x[1]; x[2] += w * p.x[2]; }
};

struct Shape {
    Sdc::SchemeType scheme = Sdc::SCHEME_CATMARK;
    Sdc::Options options;
    std::vector<Point> vertices;
    std::vector<int> sizes, indices, creasePairs, cornerVertices, holes;
    std::vector<float> creaseWeights, cornerWeights;
};

static void fail(std::string const & message) {
    std::fprintf(stderr, "opensubdiv peer: %s\n", message.c_str());
    std::exit(1);
}

static Shape read_shape(char const * path) {
    std::ifstream in(path);
    if (!in) fail(std::string("cannot read ") + path);
    Shape shape;
    std::string key, value;
    in >> key >> value;
    if (key != "scheme") fail("expected scheme");
    shape.scheme = value == "bilinear" ? Sdc::SCHEME_BILINEAR : value == "loop" ? Sdc::SCHEME_LOOP : Sdc::SCHEME_CATMARK;
    in >> key >> value;
    if (key != "boundary") fail("expected boundary");
    shape.options.SetVtxBoundaryInterpolation(value == "none" ? Sdc::Options::VTX_BOUNDARY_NONE
        : value == "edge-and-corner" ? Sdc::Options::VTX_BOUNDARY_EDGE_AND_CORNER : Sdc::Options::VTX_BOUNDARY_EDGE_ONLY);
    in >> key >> value;
    if (key != "creasing") fail("expected creasing");
    shape.options.SetCreasingMethod(value == "chaikin" ? Sdc::Options::CREASE_CHAIKIN : Sdc::Options::CREASE_UNIFORM);
    in >> key >> value;
    if (key != "triangles") fail("expected triangles");
    shape.options.SetTriangleSubdivision(value == "smooth" ? Sdc::Options::TRI_SUB_SMOOTH : Sdc::Options::TRI_SUB_CATMARK);
    int count;
    in >> key >> count;
    if (key != "vertices") fail("expected vertices");
    shape.vertices.resize(count);
    for (Point & p : shape.vertices) in >> p.x[0] >> p.x[1] >> p.x[2];
    in >> key >> count;
    if (key != "faces") fail("expected faces");
    for (int f = 0; f < count; ++f) {
        int k;
        in >> k;
        shape.sizes.push_back(k);
        for (int c = 0; c < k; ++c) { int v; in >> v; shape.indices.push_back(v); }
    }
    in >> key >> count;
    if (key != "creases") fail("expected creases");
    for (int e = 0; e < count; ++e) {
        int a, b; float s;
        in >> a >> b >> s;
        shape.creasePairs.push_back(a); shape.creasePairs.push_back(b); shape.creaseWeights.push_back(s);
    }
    in >> key >> count;
    if (key != "corners") fail("expected corners");
    for (int e = 0; e < count; ++e) {
        int v; float s;
        in >> v >> s;
        shape.cornerVertices.push_back(v); shape.cornerWeights.push_back(s);
    }
    in >> key >> count;
    if (key != "holes") fail("expected holes");
    for (int e = 0; e < count; ++e) { int f; in >> f; shape.holes.push_back(f); }
    if (!in) fail("truncated shape file");
    return shape;
}

static Far::TopologyRefiner * make_refiner(Shape const & shape) {
    Far::TopologyDescriptor desc;
    desc.numVertices = (int)shape.vertices.size();
    desc.numFaces = (int)shape.sizes.size();
    desc.numVertsPerFace = shape.sizes.data();
    desc.vertIndicesPerFace = shape.indices.data();
    desc.numCreases = (int)shape.creaseWeights.size();
    desc.creaseVertexIndexPairs = shape.creasePairs.data();
    desc.creaseWeights = shape.creaseWeights.data();
    desc.numCorners = (int)shape.cornerWeights.size();
    desc.cornerVertexIndices = shape.cornerVertices.data();
    desc.cornerWeights = shape.cornerWeights.data();
    desc.numHoles = (int)shape.holes.size();
    desc.holeIndices = shape.holes.data();
    typedef Far::TopologyRefinerFactory<Far::TopologyDescriptor> Factory;
    Far::TopologyRefiner * refiner = Factory::Create(desc, Factory::Options(shape.scheme, shape.options));
    if (!refiner) fail("TopologyRefinerFactory::Create failed");
    return refiner;
}
