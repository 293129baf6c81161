// Fused gather, products, cross product and normalisation of a surface layout's groups.
//
// One XLA FFI call evaluates every group of a layout: for each output row,
// point = W[r] . P[gather], and with normals also du = Wu[r] . P[gather],
// dv = Wv[r] . P[gather], normal = du x dv / |du x dv| (0 where du x dv = 0
// in groups flagged safe). Rows are written in the layout's output order
// (see subdiv_jax.topology.layout.Group), so results equal the XLA
// formulation up to float rounding: the order of additions, and for
// separable groups (below) products of the factors' rounded values in place
// of the table's rounded entries. Lane products skip exact zero weights
// (below): a control point that is inf or NaN spoils only the rows that
// weigh it, where XLA's 0 * inf spoils every row gathering it.
//
// Arguments: control (V, 3); the refined vertices' gather (R, w) (int32) and
// weights (R, w), which extend the control points to X (V + R, 3) with
// X[V + k] = weights[k] . X[gather[k]], gather[k] < V + k (R = 0: X = P): each
// refined vertex from points formed before it; then per group its
// matrix (shared: (kinds * rows, m); per face: a bank of K matrices
// (K, kinds * rows, m), or (K, m, kinds * rows) where transposed), gather into
// X (int32), valid rows (int32, the ascending flat indices face * rows + row)
// and each face's matrix in the bank (int32), the last two empty for a shared
// group; the rows of a separable group (below; empty otherwise); and per
// matrix and row the columns with an entry (int32 (1 or K, rows, m + 1): the
// count, then the columns; empty in separable groups), the only ones the
// lane products visit. A per-face group's runs of at least half the lanes'
// consecutive faces on one matrix, each with the same leading valid rows,
// run in SIMD lanes as a shared group does; the other faces one at a time.
// Attribute "groups": per group [shared, rows, support, faces, block_faces,
// safe, out_offset, transposed, u_width, grid, J00, J01, J10, J11].
//
// A separable shared group (u_width > 0) has a tensor-product table
// N_(a,b)(u, v) = X_a(u) Y_b(v) over columns (a, b), a-major with
// u_width = |a| and support / u_width = |b|. Its "matrix" is X, X', Y, Y' at the
// grid = n + 1 parameters k/n, (grid, |a|), (grid, |a|), (grid, |b|),
// (grid, |b|), and its rows (rows, 3) are (output row s, i, j), j-major.
// Its derivatives are turned by the integer Jacobian J:
// d/du = J00 d/du' + J10 d/dv', d/dv = J01 d/du' + J11 d/dv'.
// With normals, six more (int32 unless said): the rows without a derivative
// (undefined), their fallback triangles (T, 3) and each triangle's row in
// undefined, and the rows with limit tangent masks, their gather (R, m) and
// masks (R, 2, m) in the control's dtype. Those rows take the normal of
// t1 x t2 on the side of the summed triangle normals, the others that sum.
// A third call writes the points and the raw du, dv (stacked, (2, rows, 3)),
// a JVP's primal; a fourth transposes the maps (see "The transpose" below).
//
// Attributes "vertices" (V) and "rows" (the output rows). Frames: control
// points (frames, V, 3) give outputs (frames, rows, 3) (what vmap's
// expand_dims passes: the other buffers get leading axes of size 1), every
// frame in one call, a task's table rows reused for each frame in turn.

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <type_traits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kFields = 14;

// The element type this build runs: -DSUBDIV_JAX_FLOAT_BITS=32 or 64 builds one (half the first build),
// 0 (the default) both.
#ifndef SUBDIV_JAX_FLOAT_BITS
#define SUBDIV_JAX_FLOAT_BITS 0
#endif
static_assert(SUBDIV_JAX_FLOAT_BITS == 0 || SUBDIV_JAX_FLOAT_BITS == 32 || SUBDIV_JAX_FLOAT_BITS == 64,
              "SUBDIV_JAX_FLOAT_BITS is 32, 64 or 0 (both)");
constexpr const char* kDtypes = SUBDIV_JAX_FLOAT_BITS == 32   ? "this build of the kernel runs float32 only"
                                : SUBDIV_JAX_FLOAT_BITS == 64 ? "this build of the kernel runs float64 only"
                                                              : "control points must be float32 or float64";

// The SIMD width of the instruction set this is compiled for (-march; -DSUBDIV_JAX_VECTOR_BYTES overrides):
// vectors wider than the registers are split and spilled to the stack (AVX2 ran 64-byte vectors 15x slower).
#ifndef SUBDIV_JAX_VECTOR_BYTES
#if defined(__AVX512F__)
#define SUBDIV_JAX_VECTOR_BYTES 64
#elif defined(__AVX__)
#define SUBDIV_JAX_VECTOR_BYTES 32
#else  // SSE2 to SSE4.2, NEON
#define SUBDIV_JAX_VECTOR_BYTES 16
#endif
#endif
constexpr int kVectorBytes = SUBDIV_JAX_VECTOR_BYTES;
static_assert(kVectorBytes == 16 || kVectorBytes == 32 || kVectorBytes == 64, "vectors of 16, 32 or 64 bytes");
// Vectors per accumulator: with normals nine accumulators and their operands must stay in registers, so two
// with AVX-512's 32 registers, one with AVX2's and SSE's 16 (and NEON's 32: with two, GCC 12 for AArch64
// kept the accumulators on the stack).
#if defined(__AVX512F__)
constexpr int kBlock = 2;
#else
constexpr int kBlock = 1;
#endif

// Faces per lane chunk (a shared group's, or a run of a per-face group's faces on one matrix): 128 bytes
// in every build, formed kBlock vectors at a time (kRegisterLanes) so that the accumulators stay in
// registers while a chunk's per-row work (indices, prefetches, the normals) is shared by 32 float faces;
// and rows per chunk of a face run on its own: one vector.
template <typename T>
constexpr int kSharedLanes = 128 / sizeof(T);
template <typename T>
constexpr int kRegisterLanes = kBlock * kVectorBytes / sizeof(T);
static_assert(128 % (kBlock * kVectorBytes) == 0, "a chunk holds whole register blocks");
template <typename T>
constexpr int kRowLanes = kVectorBytes / sizeof(T);
// A task of faces run one at a time: about this many matrix entries (64 KiB of float32).
constexpr int64_t kFaceTaskEntries = 16384;
// Pool threads help only with at least this many tasks per helper.
constexpr int64_t kTasksPerHelper = 8;

// What a call writes: points; points and unit normals; or points and the raw derivatives du, dv (a JVP's
// primal), du in the second output and dv `second` values after it.
enum Mode : int { kPointsMode = 0, kNormalsMode = 1, kDerivativesMode = 2 };
template <int kMode>
constexpr bool kDerived = kMode != kPointsMode;

struct GroupView {
  bool shared;
  int64_t rows, support, faces, block_faces, out_offset;
  bool safe, transposed;
  int64_t u_width, grid;  // separable: |a| (0 otherwise) and n + 1
  int64_t jacobian[4];  // J00, J01, J10, J11
  const int32_t* separable_rows;  // (rows, 3): output row, i, j
  const void* matrix;
  const int32_t* gather;
  const int32_t* valid;
  int64_t valid_count;
  const int32_t* bank_index;  // per face, its matrix in the bank (per-face groups)
  // Per matrix (one, or the bank's) and row s: count, then the columns k where some kind's entry is not 0,
  // (rows, support + 1); null in separable groups.
  const int32_t* columns;
  int64_t second;  // derivatives mode: dv's offset from du's in the second output
};

// A unit of work: a chunk of faces of one block of a shared group, or of a per-face group (in lanes
// or one face at a time).
struct Task {
  int32_t group;
  int64_t first, count;              // faces
  int64_t block_start, block_faces;  // shared: the block holding the chunk
  // Per face, in SIMD lanes (lane_rows > 0): faces on one matrix of the bank, each with the valid rows
  // [0, lane_rows), written from the group's output row `output` on, face-major.
  int64_t output = 0, lane_rows = 0;
};

template <typename T>
inline void cross(const T* a, const T* b, T* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

template <typename T>
inline T dot(const T* a, const T* b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

// n = u x v / |u x v|; where u x v = 0, 0 in safe groups and (0 * inf) NaN elsewhere, as in the XLA formulation.
template <typename T>
inline void unit_cross(const T* u, const T* v, bool safe, T* n) {
  cross(u, v, n);
  const T squared = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
  const bool zero = safe && !(squared > 0);  // NaN included, as jnp.where(squared > 0, ..., 0)
  const T scale = T(1) / std::sqrt(squared);
  for (int c = 0; c < 3; ++c) n[c] = zero ? T(0) : n[c] * scale;
}

// unit_cross lane by lane (in SIMD), in place of du (acc[0..2]) given dv (acc[3..5]).
template <typename T, int kLanes>
inline void normalised_cross(T (*acc)[kLanes], bool safe) {
  for (int f = 0; f < kLanes; ++f) {
    const T u[3] = {acc[0][f], acc[1][f], acc[2][f]}, v[3] = {acc[3][f], acc[4][f], acc[5][f]};
    T n[3];
    unit_cross(u, v, safe, n);
    for (int c = 0; c < 3; ++c) acc[c][f] = n[c];
  }
}

// The first count lanes of three accumulators (x, y, z) as (count, 3) rows, `stride` rows apart.
template <typename T, int kLanes>
inline void store(const T (*acc)[kLanes], int64_t count, T* out, int64_t stride) {
  for (int64_t f = 0; f < count; ++f) {
    T* row = out + 3 * f * stride;
    row[0] = acc[0][f];
    row[1] = acc[1][f];
    row[2] = acc[2][f];
  }
}

// acc[0..2] += w * x for the x, y, z vectors of kLanes lanes each at x, kStride apart (acc[0..2] = w * x when
// kFirst: zeroing the accumulators in memory first would cost about as much as a column). In explicit vectors:
// as a plain loop over the lanes, GCC 12 vectorised the points-only kernels across columns instead, with
// hardware gathers (Loop's points 3x slower than its points and normals).
template <typename T, int kLanes, bool kFirst = false, int kStride = kLanes>
inline void accumulate(T (*acc)[kLanes], T w, const T* x) {
  typedef T Vector __attribute__((vector_size(kVectorBytes)));  // (GCC ignores the attribute on a dependent `using`)
  constexpr int kPerVector = kVectorBytes / sizeof(T);
  static_assert(sizeof(Vector) == kVectorBytes && kLanes % kPerVector == 0, "lanes come in whole vectors");
  for (int c = 0; c < 3; ++c)
    for (int h = 0; h < kLanes; h += kPerVector) {
      Vector lanes, sum;
      __builtin_memcpy(&lanes, x + c * kStride + h, sizeof(Vector));
      if constexpr (kFirst) {
        sum = w * lanes;
      } else {
        __builtin_memcpy(&sum, acc[c] + h, sizeof(Vector));
        sum += w * lanes;
      }
      __builtin_memcpy(acc[c] + h, &sum, sizeof(Vector));
    }
}

// A control point's x, y, z, all loaded before the caller stores any: a gather's scratch might alias the
// control points for all the compiler knows, and reloading after each store halves the gather's speed.
template <typename T>
inline std::array<T, 3> load_point(const T* control, int32_t index) {
  const T* p = control + 3 * static_cast<int64_t>(index);
  return {p[0], p[1], p[2]};
}

// The support of faces [first, first + count) in SIMD lanes: (m, 3, lanes), zero lanes past count.
template <typename T, int kLanes>
T* gather_lanes(const GroupView& g, const T* control, const Task& t, std::vector<T>& scratch, int64_t extra) {
  const int64_t m = g.support;
  scratch.resize(static_cast<size_t>(m * 3 * kLanes + extra));
  T* gathered = scratch.data();
  if (t.count < kLanes)
    for (int64_t k = 0; k < 3 * m; ++k) std::fill(gathered + k * kLanes + t.count, gathered + (k + 1) * kLanes, T(0));
  for (int64_t f = 0; f < t.count; ++f) {
    const int32_t* index = g.gather + (t.first + f) * m;
    for (int64_t k = 0; k < m; ++k) {
      const auto [x, y, z] = load_point(control, index[k]);
      T* lanes = gathered + k * 3 * kLanes + f;
      lanes[0] = x;
      lanes[kLanes] = y;
      lanes[2 * kLanes] = z;
    }
  }
  return gathered;
}

// A chunk's output row in its lanes: the point, and the unit normal of du (acc[3..5]) x dv (acc[6..8]), from
// row `base` on, lanes `stride` rows apart.
template <typename T, int kMode, int kLanes>
inline void write_lanes(const GroupView& g, const Task& t, int64_t base, int64_t stride, T (*acc)[kLanes], T* points,
                        T* normals) {
  store(acc, t.count, points + 3 * base, stride);
  if constexpr (kMode == kNormalsMode) {
    normalised_cross<T, kLanes>(acc + 3, g.safe);
    store(acc + 3, t.count, normals + 3 * base, stride);
  } else if constexpr (kMode == kDerivativesMode) {
    store(acc + 3, t.count, normals + 3 * base, stride);
    store(acc + 6, t.count, normals + g.second + 3 * base, stride);
  }
}

// Output rows a shared chunk writes this many sample rows ahead are prefetched for writing: its outputs
// are new cache lines (tens of MB a call), and without it their reads for ownership stall the stores
// (calls at n = 16 1.06x faster for Butterfly, 1.13-1.27x for Catmull-Clark, Kobbelt and Loop; 2 and 4
// rows ahead alike).
constexpr int64_t kPrefetchRowsAhead = 2;

// Output row s of a shared group's chunk (its block is sample-major).
template <typename T, int kMode, int kLanes>
inline void write_row(const GroupView& g, const Task& t, int64_t s, T (*acc)[kLanes], T* points, T* normals) {
  const int64_t base = g.out_offset + t.block_start * g.rows + s * t.block_faces + (t.first - t.block_start);
  write_lanes<T, kMode, kLanes>(g, t, base, 1, acc, points, normals);
  if (s + kPrefetchRowsAhead < g.rows) {
    const int64_t ahead = 3 * (base + kPrefetchRowsAhead * t.block_faces);
    const int64_t bytes = 3 * t.count * static_cast<int64_t>(sizeof(T));
    for (int64_t b = 0; b < bytes + 63; b += 64) {
      __builtin_prefetch(reinterpret_cast<const char*>(points + ahead) + b, 1, 0);
      if constexpr (kDerived<kMode>) __builtin_prefetch(reinterpret_cast<const char*>(normals + ahead) + b, 1, 0);
      if constexpr (kMode == kDerivativesMode)
        __builtin_prefetch(reinterpret_cast<const char*>(normals + g.second + ahead) + b, 1, 0);
    }
  }
}

// Rows [0, rows) of one matrix for faces [first, first + count), faces in SIMD lanes: entry (kind row r,
// column k) at W[r * row_stride + k * column_stride], kind rows `kind_rows` apart, over each row's columns
// with an entry (count, then columns; see GroupView); each row s to write(s, acc).
template <typename T, int kMode, int kLanes, typename Write>
[[gnu::noinline]]  // each kernel its own symbol, for profiles and reading its assembly
void lane_products(const GroupView& g, const T* control, const Task& t, const T* W, const int32_t* columns,
                   int64_t rows, int64_t kind_rows, int64_t row_stride, int64_t column_stride,
                   std::vector<T>& scratch, Write write) {
  const int64_t m = g.support;
  const T* gathered = gather_lanes<T, kLanes>(g, control, t, scratch, 0);
  const int64_t du = kind_rows * row_stride, dv = 2 * du;
  constexpr int kAccumulators = kDerived<kMode> ? 9 : 3, kBlockLanes = kRegisterLanes<T>;
  for (int64_t s = 0; s < rows; ++s) {
    alignas(64) T acc[kAccumulators][kLanes];
    const T* w = W + s * row_stride;
    const int32_t* list = columns + s * (m + 1);
    // Unsigned minima: a bad list gives wrong rows, never a read outside the buffers.
    const int64_t count = std::min<uint32_t>(list[0], m);
    auto column = [&](int64_t j) -> int64_t { return std::min<uint32_t>(list[1 + j], m - 1); };
    for (int h = 0; h < kLanes; h += kBlockLanes) {  // one register block of lanes at a time
      alignas(64) T block[kAccumulators][kBlockLanes];
      // Column j's terms of every kind; the first sets the accumulators (first: a std::bool_constant).
      auto add = [&](int64_t j, auto first) {
        constexpr bool kFirst = decltype(first)::value;
        const int64_t k = column(j);
        const T* x = gathered + k * 3 * kLanes + h;
        const T* entry = w + k * column_stride;
        accumulate<T, kBlockLanes, kFirst, kLanes>(block, entry[0], x);
        if constexpr (kDerived<kMode>) {
          accumulate<T, kBlockLanes, kFirst, kLanes>(block + 3, entry[du], x);
          accumulate<T, kBlockLanes, kFirst, kLanes>(block + 6, entry[dv], x);
        }
      };
      if (count == 0 || h >= t.count)  // (lanes past the chunk's faces are never written)
        for (auto& lanes : block) std::fill(lanes, lanes + kBlockLanes, T(0));
      else
        add(0, std::true_type{});
      for (int64_t j = 1; j < count && h < t.count; ++j) add(j, std::false_type{});
      for (int a = 0; a < kAccumulators; ++a) std::copy(block[a], block[a] + kBlockLanes, acc[a] + h);
    }
    write(s, acc);
  }
}

// Faces [first, first + count) of a shared group: one matrix, faces in SIMD lanes.
template <typename T, int kMode, int kLanes>
void shared_chunk(const GroupView& g, const T* control, const Task& t, T* points, T* normals,
                  std::vector<T>& scratch) {
  lane_products<T, kMode, kLanes>(g, control, t, static_cast<const T*>(g.matrix), g.columns, g.rows, g.rows,
                                     g.support, 1, scratch, [&](int64_t s, T (*acc)[kLanes]) {
                                       write_row<T, kMode, kLanes>(g, t, s, acc, points, normals);
                                     });
}

// Faces [first, first + count) of a per-face group that share one matrix of the bank and have the valid
// rows [0, lane_rows) each: as a shared group, faces in SIMD lanes, the padding rows skipped.
template <typename T, int kMode, int kLanes>
void bank_chunk(const GroupView& g, const T* control, const Task& t, T* points, T* normals,
                std::vector<T>& scratch) {
  const int64_t m = g.support, width = (kDerived<kMode> ? 3 : 1) * g.rows;
  const int64_t matrix = g.bank_index[t.first];
  const T* W = static_cast<const T*>(g.matrix) + matrix * m * width;
  const int32_t* columns = g.columns + matrix * g.rows * (m + 1);
  const int64_t row_stride = g.transposed ? 1 : m, column_stride = g.transposed ? width : 1;
  lane_products<T, kMode, kLanes>(g, control, t, W, columns, t.lane_rows, g.rows, row_stride, column_stride, scratch,
                                     [&](int64_t s, T (*acc)[kLanes]) {
                                       write_lanes<T, kMode, kLanes>(g, t, g.out_offset + t.output + s, t.lane_rows,
                                                                        acc, points, normals);
                                     });
}

// A separable group's factors X, X', Y, Y' (see the header) and its Jacobian's entries.
template <typename T>
struct Factors {
  const T *X, *Xu, *Y, *Yv;
  bool turned;
  T j00, j01, j10, j11;
  explicit Factors(const GroupView& g)
      : X(static_cast<const T*>(g.matrix)), Xu(X + g.grid * g.u_width), Y(Xu + g.grid * g.u_width),
        Yv(Y + g.grid * (g.support / g.u_width)),
        turned(!(g.jacobian[0] == 1 && g.jacobian[1] == 0 && g.jacobian[2] == 0 && g.jacobian[3] == 1)),
        j00(T(g.jacobian[0])), j01(T(g.jacobian[1])), j10(T(g.jacobian[2])), j11(T(g.jacobian[3])) {}
};

// Faces [first, first + count) of a separable shared group (see the header), faces in SIMD lanes: for
// each j the v-contractions A_a = sum_b Y_b(v_j) P_ab and B_a = sum_b Y_b'(v_j) P_ab, then per row
// (i, j) point = sum_a X_a(u_i) A_a, d/du' = sum_a X_a'(u_i) A_a, d/dv' = sum_a X_a(u_i) B_a.
template <typename T, int kMode, int kLanes>
[[gnu::noinline]]
void separable_chunk(const GroupView& g, const T* control, const Task& t, T* points, T* normals,
                     std::vector<T>& scratch) {
  const int64_t m = g.support, na = g.u_width, nb = m / na;
  constexpr int kContractions = kDerived<kMode> ? 2 : 1;
  T* gathered = gather_lanes<T, kLanes>(g, control, t, scratch, kContractions * na * 3 * kLanes);  // (a, b, 3, lanes)
  T* contracted = gathered + m * 3 * kLanes;  // A then B: (a, 3, lanes) each
  const Factors<T> factors(g);
  const auto [X, Xu, Y, Yv, turned, j00, j01, j10, j11] = factors;
  constexpr int kBlockLanes = kRegisterLanes<T>;  // as in lane_products: one register block at a time
  const int64_t blocks_end = std::min<int64_t>(kLanes, t.count);  // lanes past the chunk's faces: never written
  int64_t current = -1;
  for (int64_t q = 0; q < g.rows; ++q) {
    const int32_t* row = g.separable_rows + 3 * q;
    const int64_t s = row[0], i = row[1], j = row[2];
    if (j != current) {
      for (int e = 0; e < kContractions; ++e) {
        const T* y = (e == 0 ? Y : Yv) + j * nb;
        for (int64_t a = 0; a < na; ++a)
          for (int64_t h = 0; h < blocks_end; h += kBlockLanes) {
            alignas(64) T block[3][kBlockLanes];
            const T* x = gathered + a * nb * 3 * kLanes + h;
            accumulate<T, kBlockLanes, true, kLanes>(block, y[0], x);
            for (int64_t b = 1; b < nb; ++b) accumulate<T, kBlockLanes, false, kLanes>(block, y[b], x + b * 3 * kLanes);
            for (int c = 0; c < 3; ++c)
              std::copy(block[c], block[c] + kBlockLanes, contracted + ((e * na + a) * 3 + c) * kLanes + h);
          }
      }
      current = j;
    }
    alignas(64) T acc[kDerived<kMode> ? 9 : 3][kLanes];
    int64_t h = 0;
    for (; h < blocks_end; h += kBlockLanes) {
      alignas(64) T block[kDerived<kMode> ? 9 : 3][kBlockLanes];
      const T* A = contracted + h;
      accumulate<T, kBlockLanes, true, kLanes>(block, X[i * na], A);
      if constexpr (kDerived<kMode>) {
        accumulate<T, kBlockLanes, true, kLanes>(block + 3, Xu[i * na], A);
        accumulate<T, kBlockLanes, true, kLanes>(block + 6, X[i * na], A + na * 3 * kLanes);
      }
      for (int64_t a = 1; a < na; ++a) {
        const T* x = A + a * 3 * kLanes;
        accumulate<T, kBlockLanes, false, kLanes>(block, X[i * na + a], x);
        if constexpr (kDerived<kMode>) {
          accumulate<T, kBlockLanes, false, kLanes>(block + 3, Xu[i * na + a], x);
          accumulate<T, kBlockLanes, false, kLanes>(block + 6, X[i * na + a], x + na * 3 * kLanes);
        }
      }
      if constexpr (kDerived<kMode>) {
        if (turned)
          for (int c = 0; c < 3; ++c)
            for (int f = 0; f < kBlockLanes; ++f) {
              const T du = block[3 + c][f], dv = block[6 + c][f];
              block[3 + c][f] = j00 * du + j10 * dv;
              block[6 + c][f] = j01 * du + j11 * dv;
            }
      }
      for (auto& lanes : block) std::copy(lanes, lanes + kBlockLanes, acc[&lanes - block] + h);
    }
    for (auto& lanes : acc) std::fill(lanes + h, lanes + kLanes, T(0));
    write_row<T, kMode, kLanes>(g, t, s, acc, points, normals);
  }
}

// Faces [first, first + count) of a per-face group: each face's matrix transposed, (m, kinds * rows),
// so that its rows sit in SIMD lanes; every row is formed, the valid ones written.
template <typename T, int kMode, int kLanes>
[[gnu::noinline]]
void face_rows(const GroupView& g, const T* control, const Task& t, T* points, T* normals, std::vector<T>& scratch) {
  constexpr int kAccumulators = kDerived<kMode> ? 9 : 3;
  constexpr int kOutputs = kMode == kDerivativesMode ? 9 : kAccumulators == 9 ? 6 : 3;
  const int64_t m = g.support, rows = g.rows, width = (kDerived<kMode> ? 3 : 1) * rows;
  const T* W = static_cast<const T*>(g.matrix);
  scratch.resize(static_cast<size_t>(kOutputs * rows + 3 * m));
  T* formed = scratch.data();              // (outputs: point x, y, z, normal x, y, z; rows)
  T* gathered = formed + kOutputs * rows;  // (m, 3)
  const int32_t* valid_end = g.valid + g.valid_count;
  const int32_t* o = std::lower_bound(g.valid, valid_end, t.first * rows);
  for (int64_t face = t.first; face < t.first + t.count; ++face) {
    const int32_t* index = g.gather + face * m;
    for (int64_t k = 0; k < m; ++k) {
      const auto [x, y, z] = load_point(control, index[k]);
      gathered[3 * k] = x, gathered[3 * k + 1] = y, gathered[3 * k + 2] = z;
    }
    const T* w = W + static_cast<int64_t>(g.bank_index[face]) * m * width;
    for (int64_t r0 = 0; r0 < rows; r0 += kLanes) {
      const int64_t lanes = std::min<int64_t>(kLanes, rows - r0);
      alignas(64) T acc[kAccumulators][kLanes] = {};
      for (int64_t k = 0; k < m; ++k) {
        const T x = gathered[3 * k], y = gathered[3 * k + 1], z = gathered[3 * k + 2];
        const T* column = w + k * width + r0;
        for (int64_t l = 0; l < lanes; ++l) {
          const T a = column[l];
          acc[0][l] += a * x;
          acc[1][l] += a * y;
          acc[2][l] += a * z;
          if constexpr (kDerived<kMode>) {
            const T b = column[rows + l], c = column[2 * rows + l];
            acc[3][l] += b * x;
            acc[4][l] += b * y;
            acc[5][l] += b * z;
            acc[6][l] += c * x;
            acc[7][l] += c * y;
            acc[8][l] += c * z;
          }
        }
      }
      if constexpr (kMode == kNormalsMode) normalised_cross<T, kLanes>(acc + 3, g.safe);
      for (int a = 0; a < kOutputs; ++a) std::copy(acc[a], acc[a] + lanes, formed + a * rows + r0);
    }
    for (; o < valid_end && *o < (face + 1) * rows; ++o) {
      const int64_t r = *o - face * rows, out = g.out_offset + (o - g.valid);
      for (int c = 0; c < 3; ++c) points[3 * out + c] = formed[c * rows + r];
      if constexpr (kDerived<kMode>)
        for (int c = 0; c < 3; ++c) normals[3 * out + c] = formed[(3 + c) * rows + r];
      if constexpr (kMode == kDerivativesMode)
        for (int c = 0; c < 3; ++c) normals[g.second + 3 * out + c] = formed[(6 + c) * rows + r];
    }
  }
}

// Output rows [first, first + count) of a per-face group with few rows per face: one dot product per
// row and kind over the face's support (its matrix as stored, (kinds * rows, m)).
template <typename T, int kMode>
[[gnu::noinline]]
void face_dots(const GroupView& g, const T* control, const Task& t, T* points, T* normals, std::vector<T>& scratch) {
  const int64_t m = g.support, rows = g.rows, kinds = kDerived<kMode> ? 3 : 1;
  const T* W = static_cast<const T*>(g.matrix);
  scratch.resize(static_cast<size_t>(m) * 3);
  const int32_t* valid_end = g.valid + g.valid_count;
  const int32_t* o = std::lower_bound(g.valid, valid_end, t.first * rows);
  int64_t loaded = -1;
  for (; o < valid_end && *o < (t.first + t.count) * rows; ++o) {
    const int64_t face = *o / rows, r = *o % rows, out = g.out_offset + (o - g.valid);
    if (face != loaded) {
      const int32_t* index = g.gather + face * m;
      for (int64_t k = 0; k < m; ++k) {
        const auto [x, y, z] = load_point(control, index[k]);
        scratch[k] = x, scratch[m + k] = y, scratch[2 * m + k] = z;
      }
      loaded = face;
    }
    const T *x = scratch.data(), *y = x + m, *z = y + m;
    const T* w = W + (static_cast<int64_t>(g.bank_index[face]) * kinds * rows + r) * m;
    T acc[9] = {};
    for (int64_t k = 0; k < m; ++k) {
      acc[0] += w[k] * x[k];
      acc[1] += w[k] * y[k];
      acc[2] += w[k] * z[k];
    }
    T* p = points + 3 * out;
    for (int c = 0; c < 3; ++c) p[c] = acc[c];
    if constexpr (kDerived<kMode>) {
      const T* wu = w + rows * m;
      const T* wv = wu + rows * m;
      for (int64_t k = 0; k < m; ++k) {
        acc[3] += wu[k] * x[k];
        acc[4] += wu[k] * y[k];
        acc[5] += wu[k] * z[k];
        acc[6] += wv[k] * x[k];
        acc[7] += wv[k] * y[k];
        acc[8] += wv[k] * z[k];
      }
      if constexpr (kMode == kNormalsMode) {
        unit_cross(acc + 3, acc + 6, g.safe, normals + 3 * out);
      } else {
        for (int c = 0; c < 3; ++c) normals[3 * out + c] = acc[3 + c], normals[g.second + 3 * out + c] = acc[6 + c];
      }
    }
  }
}

template <typename T, int kMode>
void run_task(const GroupView& g, const T* control, const Task& t, T* points, T* normals, std::vector<T>& scratch) {
  if (g.shared && g.u_width)
    separable_chunk<T, kMode, kSharedLanes<T>>(g, control, t, points, normals, scratch);
  else if (g.shared)
    shared_chunk<T, kMode, kSharedLanes<T>>(g, control, t, points, normals, scratch);
  else if (t.lane_rows)
    bank_chunk<T, kMode, kSharedLanes<T>>(g, control, t, points, normals, scratch);
  else if (g.transposed)
    face_rows<T, kMode, kRowLanes<T>>(g, control, t, points, normals, scratch);
  else
    face_dots<T, kMode>(g, control, t, points, normals, scratch);
}

struct Fallback {
  const int32_t *undefined, *triangles, *owner, *tangent_rows, *tangent_gather;
  const void* tangent_weights;
  int64_t count, triangle_count, tangent_count, support;
};

// The normals of the rows without a derivative (see the header), after every row is written.
template <typename T>
void fallback_normals(const Fallback& f, const T* control, const T* points, T* normals) {
  std::vector<T> estimate(3 * f.count, T(0));
  for (int64_t t = 0; t < f.triangle_count; ++t) {
    const T* a = points + 3 * static_cast<int64_t>(f.triangles[3 * t]);
    const T* b = points + 3 * static_cast<int64_t>(f.triangles[3 * t + 1]);
    const T* c = points + 3 * static_cast<int64_t>(f.triangles[3 * t + 2]);
    const T u[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]}, v[3] = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
    T n[3];
    cross(u, v, n);
    T* e = estimate.data() + 3 * static_cast<int64_t>(f.owner[t]);
    for (int k = 0; k < 3; ++k) e[k] += n[k];
  }
  const T* weights = static_cast<const T*>(f.tangent_weights);
  for (int64_t r = 0; r < f.tangent_count; ++r) {
    T tangents[2][3] = {};
    for (int side = 0; side < 2; ++side)
      for (int64_t k = 0; k < f.support; ++k) {
        const T w = weights[(r * 2 + side) * f.support + k];
        const T* p = control + 3 * static_cast<int64_t>(f.tangent_gather[r * f.support + k]);
        for (int c = 0; c < 3; ++c) tangents[side][c] += w * p[c];
      }
    T limit[3];
    cross(tangents[0], tangents[1], limit);
    T* e = estimate.data() + 3 * static_cast<int64_t>(f.tangent_rows[r]);
    // Tangents that span no plane for these control points (a collapsed cage) keep the estimate.
    const T eps = std::numeric_limits<T>::epsilon();
    const T along = dot(limit, limit), first = dot(tangents[0], tangents[0]), second = dot(tangents[1], tangents[1]);
    if (!(along > eps * eps * first * second)) continue;
    const T sign = limit[0] * e[0] + limit[1] * e[1] + limit[2] * e[2] < 0 ? T(-1) : T(1);
    for (int c = 0; c < 3; ++c) e[c] = sign * limit[c];
  }
  for (int64_t u = 0; u < f.count; ++u) {
    const T* e = estimate.data() + 3 * u;
    const T scale = T(1) / std::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    T* n = normals + 3 * static_cast<int64_t>(f.undefined[u]);
    for (int c = 0; c < 3; ++c) n[c] = e[c] * scale;
  }
}

// The tasks of a per-face group. Runs of at least lanes / 2 consecutive faces on one matrix of the bank,
// each face with the same valid rows [0, r), go in SIMD lanes (bank_chunk), in chunks of equal size; the
// others one face at a time.
inline void face_tasks(const GroupView& g, int32_t group, int64_t lanes, std::vector<Task>& tasks) {
  const int64_t step = std::max<int64_t>(1, kFaceTaskEntries / std::max<int64_t>(1, g.support * g.rows));
  const int32_t *valid = g.valid, *valid_end = g.valid + g.valid_count;
  auto first_output = [&](int64_t face) { return std::lower_bound(valid, valid_end, face * g.rows) - valid; };
  auto one_by_one = [&](int64_t begin, int64_t end) {
    for (int64_t f = begin; f < end; f += step) tasks.push_back({group, f, std::min(step, end - f), 0, 0});
  };
  int64_t pending = 0;  // faces [pending, f) still to run one at a time
  for (int64_t f = 0; f < g.faces;) {
    int64_t end = f + 1;
    while (end < g.faces && g.bank_index[end] == g.bank_index[f]) ++end;
    const int64_t output = first_output(f), lane_rows = first_output(f + 1) - output;
    bool leading = end - f >= lanes / 2 && lane_rows > 0 && output + (end - f) * lane_rows <= g.valid_count;
    for (int64_t h = f, at = output; leading && h < end; ++h) {  // each face's rows exactly [0, lane_rows)
      for (int64_t s = 0; leading && s < lane_rows; ++s, ++at) leading = valid[at] == h * g.rows + s;
      leading = leading && (at == g.valid_count || valid[at] >= (h + 1) * g.rows);
    }
    if (leading) {
      one_by_one(pending, f);
      const int64_t chunks = (end - f + lanes - 1) / lanes, size = (end - f + chunks - 1) / chunks;
      for (int64_t c = f; c < end; c += size) {
        Task t{group, c, std::min(size, end - c), 0, 0};
        t.output = output + (c - f) * lane_rows;
        t.lane_rows = lane_rows;
        tasks.push_back(t);
      }
      pending = end;
    }
    f = end;
  }
  one_by_one(pending, g.faces);
}

// Work shared between the calling thread and pool threads. A pool task that
// starts after the caller has closed the queue does nothing, so the caller
// waits only for tasks already running (never on a task the pool has not
// started, which could deadlock a busy pool).
struct Queue {
  std::atomic<int64_t> next{0};
  std::mutex mutex;
  std::condition_variable done;
  int running = 0;
  bool closed = false;
};

// work(item, scratch) for items [0, items), on the calling thread and pool threads, one helper per
// `per_helper` items (large items, such as a whole frame, take 1).
template <typename T, typename Work>
void parallel(ffi::ThreadPool& pool, int64_t items, Work work, int64_t per_helper = kTasksPerHelper) {
  auto drain = [&work, items](std::atomic<int64_t>& next) {
    std::vector<T> scratch;
    for (int64_t i = next.fetch_add(1); i < items; i = next.fetch_add(1)) work(i, scratch);
  };
  auto queue = std::make_shared<Queue>();
  // The caller works too: with the pool's threads beside it, one helper fewer keeps one thread per core.
  const int64_t helpers = std::min<int64_t>({pool.num_threads() - 1, items / per_helper, items - 1});
  for (int64_t h = 0; h < helpers; ++h) {
    pool.Schedule([queue, &drain]() {
      {
        std::lock_guard<std::mutex> lock(queue->mutex);
        if (queue->closed) return;
        ++queue->running;
      }
      drain(queue->next);
      std::lock_guard<std::mutex> lock(queue->mutex);
      if (--queue->running == 0) queue->done.notify_all();
    });
  }
  drain(queue->next);
  std::unique_lock<std::mutex> lock(queue->mutex);
  queue->closed = true;
  queue->done.wait(lock, [&] { return queue->running == 0; });
}

constexpr int64_t kHead = 3;      // control points (or cotangents), refined gather, refined weights
constexpr int64_t kPerGroup = 6;  // matrix, gather, valid rows, bank index, separable rows, columns

// The refined vertices' gather and weights, checked: (R, w) each, R = 0 for none.
struct Refined {
  const int32_t* gather = nullptr;
  const void* weights = nullptr;
  int64_t count = 0, width = 0;
};

inline ffi::Error refined_view(ffi::RemainingArgs& args, int64_t at, ffi::DataType dtype, int64_t vertices,
                               Refined& r) {
  auto gather = args.get<ffi::AnyBuffer>(at);
  auto weights = args.get<ffi::AnyBuffer>(at + 1);
  if (!gather.has_value() || !weights.has_value()) return ffi::Error::InvalidArgument("bad refined-vertex buffers");
  const auto shape = gather->dimensions();  // (vmap adds leading axes of size 1)
  const int64_t rank = static_cast<int64_t>(shape.size());
  if (rank < 2 || weights->element_count() != gather->element_count() || weights->element_type() != dtype ||
      static_cast<int64_t>(gather->element_count()) != shape[rank - 2] * shape[rank - 1])
    return ffi::Error::InvalidArgument("refined gather and weights must both be (R, w), in the control's dtype");
  r.count = shape[rank - 2], r.width = shape[rank - 1];
  r.gather = static_cast<const int32_t*>(gather->untyped_data());
  r.weights = weights->untyped_data();
  for (int64_t k = 0; k < r.count * r.width; ++k)
    if (r.gather[k] < 0 || r.gather[k] >= vertices + k / r.width)
      return ffi::Error::InvalidArgument("refined gather out of range");
  return ffi::Error::Success();
}

// Each group's view and tasks from its six buffers from args[first] on and its fields (see the header).
// kinds: the kinds stacked in its matrices. Transposes pass dense, untransposed matrices (u_width 0).
template <typename T>
ffi::Error group_views(ffi::RemainingArgs& args, int64_t first, ffi::Span<const int64_t> groups, int64_t kinds,
                       ffi::DataType dtype, std::vector<GroupView>& views, std::vector<Task>& tasks) {
  const int64_t count = static_cast<int64_t>(groups.size()) / kFields;
  views.resize(count);
  for (int64_t i = 0; i < count; ++i) {
    const int64_t* d = groups.begin() + i * kFields;
    auto matrix = args.get<ffi::AnyBuffer>(first + kPerGroup * i);
    auto gather = args.get<ffi::AnyBuffer>(first + kPerGroup * i + 1);
    auto valid = args.get<ffi::AnyBuffer>(first + kPerGroup * i + 2);
    auto bank_index = args.get<ffi::AnyBuffer>(first + kPerGroup * i + 3);
    auto separable_rows = args.get<ffi::AnyBuffer>(first + kPerGroup * i + 4);
    auto columns = args.get<ffi::AnyBuffer>(first + kPerGroup * i + 5);
    if (!matrix.has_value() || !gather.has_value() || !valid.has_value() || !bank_index.has_value() ||
        !separable_rows.has_value() || !columns.has_value())
      return ffi::Error::InvalidArgument("bad group buffers");
    GroupView& g = views[i];
    g.shared = d[0] != 0;
    g.rows = d[1];
    g.support = d[2];
    g.faces = d[3];
    g.block_faces = d[4];
    g.safe = d[5] != 0;
    g.out_offset = d[6];
    g.transposed = d[7] != 0;
    g.u_width = d[8];
    g.grid = d[9];
    for (int e = 0; e < 4; ++e) g.jacobian[e] = d[10 + e];
    g.separable_rows = static_cast<const int32_t*>(separable_rows->untyped_data());
    g.matrix = matrix->untyped_data();
    g.gather = static_cast<const int32_t*>(gather->untyped_data());
    g.valid = static_cast<const int32_t*>(valid->untyped_data());
    g.valid_count = static_cast<int64_t>(valid->element_count());
    g.bank_index = static_cast<const int32_t*>(bank_index->untyped_data());
    g.second = 0;
    if (g.u_width) {
      if (!g.shared || g.u_width < 0 || g.support < g.u_width || g.support % g.u_width || g.grid <= 0 ||
          static_cast<int64_t>(matrix->element_count()) != 2 * g.grid * (g.u_width + g.support / g.u_width) ||
          static_cast<int64_t>(separable_rows->element_count()) != 3 * g.rows)
        return ffi::Error::InvalidArgument("separable group buffers do not match their fields");
      for (int64_t q = 0; q < g.rows; ++q) {
        const int32_t* row = g.separable_rows + 3 * q;
        if (row[0] < 0 || row[0] >= g.rows || row[1] < 0 || row[1] >= g.grid || row[2] < 0 || row[2] >= g.grid)
          return ffi::Error::InvalidArgument("separable rows out of range");
      }
    }
    const int64_t size = g.u_width ? 0 : kinds * g.rows * g.support;
    const int64_t bank = size ? static_cast<int64_t>(matrix->element_count()) / size : 0;
    if (!g.shared) {
      if (static_cast<int64_t>(bank_index->element_count()) != g.faces)
        return ffi::Error::InvalidArgument("a per-face group needs one bank index per face");
      for (int64_t f = 0; f < g.faces; ++f)
        if (g.bank_index[f] < 0 || g.bank_index[f] >= bank) return ffi::Error::InvalidArgument("bank index out of range");
    }
    const int64_t lists = static_cast<int64_t>(columns->element_count());
    g.columns = lists ? static_cast<const int32_t*>(columns->untyped_data()) : nullptr;
    if (matrix->element_type() != dtype ||
        (!g.u_width && static_cast<int64_t>(matrix->element_count()) != (g.shared ? 1 : bank) * size) ||
        lists != (g.u_width ? 0 : (g.shared ? 1 : bank) * g.rows * (g.support + 1)) ||
        static_cast<int64_t>(gather->element_count()) != g.faces * g.support ||
        (g.valid_count && (g.valid[0] < 0 || g.valid[g.valid_count - 1] >= g.faces * g.rows)))
      return ffi::Error::InvalidArgument("group buffers do not match their fields");
    if (g.faces == 0) continue;
    if (g.shared) {
      const int64_t per_block = g.block_faces, blocks = g.faces / per_block;
      for (int64_t b = 0; b <= blocks; ++b) {
        const int64_t start = b * per_block;
        const int64_t faces = b < blocks ? per_block : g.faces - start;
        if (faces <= 0) continue;
        for (int64_t f = 0; f < faces; f += kSharedLanes<T>)
          tasks.push_back({static_cast<int32_t>(i), start + f, std::min<int64_t>(kSharedLanes<T>, faces - f), start, faces});
      }
    } else {
      face_tasks(g, static_cast<int32_t>(i), kSharedLanes<T>, tasks);
    }
  }
  return ffi::Error::Success();
}

// Frames: the control points (or cotangents) are (frames, vertices, 3) flattened, outputs (frames, rows, 3)
// each; `per_frame` values per frame of a buffer of `elements` values, checked.
inline ffi::Error frame_count(int64_t elements, int64_t per_frame, int64_t& frames) {
  if (per_frame <= 0 || elements % per_frame) return ffi::Error::InvalidArgument("buffers do not hold whole frames");
  frames = elements / per_frame;
  return ffi::Error::Success();
}

template <typename T, int kMode>
ffi::Error evaluate(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups, int64_t vertices,
                    int64_t total, T* points, T* second, int64_t second_elements,
                    int64_t point_elements) {
  const int64_t count = static_cast<int64_t>(groups.size()) / kFields;
  constexpr int64_t kFallback = kMode == kNormalsMode ? 6 : 0;
  if (static_cast<int64_t>(args.size()) != kHead + kPerGroup * count + kFallback)
    return ffi::Error::InvalidArgument(
        "expected control points, the refined vertices' gather and weights, six buffers per group (and six for normals)");
  auto control_buffer = args.get<ffi::AnyBuffer>(0);
  if (!control_buffer.has_value()) return control_buffer.error();
  const ffi::DataType dtype = sizeof(T) == 4 ? ffi::DataType::F32 : ffi::DataType::F64;
  if (control_buffer->element_type() != dtype)
    return ffi::Error::InvalidArgument("control points and outputs must have one dtype");
  int64_t frames = 0;
  if (auto e = frame_count(static_cast<int64_t>(control_buffer->element_count()), 3 * vertices, frames); e.failure())
    return e;
  const int64_t second_stride = kMode == kDerivativesMode ? 6 * total : 3 * total;
  if (point_elements != frames * 3 * total || (kDerived<kMode> && second_elements != frames * second_stride))
    return ffi::Error::InvalidArgument("outputs do not match the control points' frames and the rows");
  Refined refined;
  if (auto e = refined_view(args, 1, dtype, vertices, refined); e.failure()) return e;
  // Per frame, the extended control points X (V + R, 3): each refined vertex from points formed before it.
  const T* control = static_cast<const T*>(control_buffer->untyped_data());
  const int64_t extended_count = vertices + refined.count;
  std::vector<T> extended;
  if (refined.count) {
    const T* weight = static_cast<const T*>(refined.weights);
    extended.resize(static_cast<size_t>(frames * 3 * extended_count));
    parallel<T>(pool, frames, [&](int64_t f, std::vector<T>&) {  // frames apart; within one, in order
      T* x = extended.data() + f * 3 * extended_count;
      std::copy(control + f * 3 * vertices, control + (f + 1) * 3 * vertices, x);
      for (int64_t r = 0; r < refined.count; ++r) {
        T sum[3] = {};
        for (int64_t k = 0; k < refined.width; ++k) {
          const T w = weight[r * refined.width + k];
          const T* source = x + 3 * static_cast<int64_t>(refined.gather[r * refined.width + k]);
          for (int c = 0; c < 3; ++c) sum[c] += w * source[c];
        }
        std::copy(sum, sum + 3, x + 3 * (vertices + r));
      }
    }, 1);
    control = extended.data();
  }
  std::vector<GroupView> views;
  std::vector<Task> tasks;
  if (auto e = group_views<T>(args, kHead, groups, kDerived<kMode> ? 3 : 1, dtype, views, tasks); e.failure()) return e;
  for (GroupView& g : views) g.second = 3 * total;
  const int64_t task_count = static_cast<int64_t>(tasks.size());
  // Item i: task i / frames of frame i % frames, so that one thread's consecutive items share a task's table.
  parallel<T>(pool, task_count * frames, [&](int64_t i, std::vector<T>& scratch) {
    const Task& t = tasks[i / frames];
    const int64_t f = i % frames;
    run_task<T, kMode>(views[t.group], control + f * 3 * extended_count, t, points + f * 3 * total,
                       kDerived<kMode> ? second + f * second_stride : nullptr, scratch);
  });
  if constexpr (kMode == kNormalsMode) {
    std::vector<ffi::AnyBuffer> extra;
    for (int64_t i = 0; i < 6; ++i) {
      auto buffer = args.get<ffi::AnyBuffer>(kHead + kPerGroup * count + i);
      if (!buffer.has_value()) return buffer.error();
      extra.push_back(*buffer);
    }
    Fallback fb;
    fb.undefined = static_cast<const int32_t*>(extra[0].untyped_data());
    fb.triangles = static_cast<const int32_t*>(extra[1].untyped_data());
    fb.owner = static_cast<const int32_t*>(extra[2].untyped_data());
    fb.tangent_rows = static_cast<const int32_t*>(extra[3].untyped_data());
    fb.tangent_gather = static_cast<const int32_t*>(extra[4].untyped_data());
    fb.tangent_weights = extra[5].untyped_data();
    fb.count = static_cast<int64_t>(extra[0].element_count());
    fb.triangle_count = static_cast<int64_t>(extra[2].element_count());
    fb.tangent_count = static_cast<int64_t>(extra[3].element_count());
    fb.support = fb.tangent_count ? static_cast<int64_t>(extra[4].element_count()) / fb.tangent_count : 0;
    if (fb.count)
      for (int64_t f = 0; f < frames; ++f)
        fallback_normals<T>(fb, control + f * 3 * extended_count, points + f * 3 * total, second + f * 3 * total);
  }
  return ffi::Error::Success();
}

// ---- The transpose: cotangents of the rows (see kInputs) to those of the control points.
//
// Race-free in two gathers: each task forms its faces' support cotangents S[f, k] = sum over the face's rows
// s and kinds q of W_q[s, k] ct_q[row(f, s)] (each face's slots written once, by one task); then each
// extended control point j sums the slots that gather it (a CSR from layout time: for j, the slots
// offsets[j] .. offsets[j + 1] of `slots`); last the refined vertices pass theirs back, in reverse order.

// kInputs: the inputs, per frame: the rows' cotangents of the values (1); of the values and of du, dv (2:
// (rows, 3) and (2, rows, 3)); or (3) of the values and of the unit normals n = c / |c|, c = du x dv,
// then du and dv themselves (2, rows, 3): the cotangents of du and dv are then dv x g and g x du,
// g = (ct_n - n (n . ct_n)) / |c| (0 where c = 0 in groups with undefined rows, as the formula's
// jnp.where), the transpose of the normals' tangent (I - n n^T) dc / |c|. A frame's inputs as pointers:
// values' cotangents, du, dv (their cotangents, or with normals themselves), normals' cotangents.
template <int kInputs>
constexpr int kKindsOf = kInputs == 1 ? 1 : 3;

// Of kLanes rows at once (in plain loops over the lanes that the compiler vectorises; one row: kLanes = 1),
// from the cotangents of their unit normals in ct and their du, dv, the cotangents of du and dv (above): ct
// becomes du's, du becomes dv's.
template <typename T, int kLanes>
inline void normal_cotangents(T (*ct)[kLanes], T (*du)[kLanes], const T (*dv)[kLanes], bool safe) {
  for (int f = 0; f < kLanes; ++f) {
    const T c0 = du[1][f] * dv[2][f] - du[2][f] * dv[1][f], c1 = du[2][f] * dv[0][f] - du[0][f] * dv[2][f],
            c2 = du[0][f] * dv[1][f] - du[1][f] * dv[0][f];
    const T squared = c0 * c0 + c1 * c1 + c2 * c2;
    const bool zero = safe && !(squared > 0);
    const T scale = zero ? T(0) : T(1) / std::sqrt(zero ? T(1) : squared);
    const T n0 = c0 * scale, n1 = c1 * scale, n2 = c2 * scale;
    const T along = n0 * ct[0][f] + n1 * ct[1][f] + n2 * ct[2][f];
    const T g0 = (ct[0][f] - n0 * along) * scale, g1 = (ct[1][f] - n1 * along) * scale,
            g2 = (ct[2][f] - n2 * along) * scale;
    const T u0 = du[0][f], u1 = du[1][f], u2 = du[2][f];
    ct[0][f] = dv[1][f] * g2 - dv[2][f] * g1;  // dv x g
    ct[1][f] = dv[2][f] * g0 - dv[0][f] * g2;
    ct[2][f] = dv[0][f] * g1 - dv[1][f] * g0;
    du[0][f] = g1 * u2 - g2 * u1;  // g x du
    du[1][f] = g2 * u0 - g0 * u2;
    du[2][f] = g0 * u1 - g1 * u0;
  }
}

// The rows' cotangents of each kind (values, du, dv) for rows first + f * stride (f < count), in SIMD
// lanes: (kinds, 3, kLanes), zero past count.
template <typename T, int kInputs, int kLanes>
inline void load_lanes(const T* const* ct, bool safe, int64_t first, int64_t stride, int64_t count,
                       T (*lanes)[3][kLanes]) {
  for (int q = 0; q < kKindsOf<kInputs>; ++q)
    for (int c = 0; c < 3; ++c) std::fill(lanes[q][c] + count, lanes[q][c] + kLanes, T(0));
  // With normals: their cotangents in lanes 1 and du, dv in lanes 2 and scratch `normals`, then combined.
  alignas(64) T dv[kInputs == 3 ? 3 : 1][kLanes];
  if constexpr (kInputs == 3)
    for (auto& lane : dv) std::fill(lane + count, lane + kLanes, T(0));
  const int sources[4] = {0, kInputs == 3 ? 3 : 1, kInputs == 3 ? 1 : 2, 2};  // source of lanes 0, 1, 2, dv
  for (int64_t f = 0; f < count; ++f) {
    const int64_t at = 3 * (first + f * stride);
    for (int q = 0; q < (kInputs == 1 ? 1 : 3); ++q)
      for (int c = 0; c < 3; ++c) lanes[q][c][f] = ct[sources[q]][at + c];
    if constexpr (kInputs == 3)
      for (int c = 0; c < 3; ++c) dv[c][f] = ct[sources[3]][at + c];
  }
  if constexpr (kInputs == 3) normal_cotangents<T, kLanes>(lanes[1], lanes[2], dv, safe);
}

// Rows [0, rows) of one matrix (row-major (kinds * kind_rows, m)) for faces [first, first + count) in SIMD
// lanes, the cotangent of row s of face f at row(s) + f * stride: the faces' support cotangents into slots.
template <typename T, int kInputs, int kLanes, typename Row>
[[gnu::noinline]]
void lane_transpose(const GroupView& g, const T* const* ct, const Task& t, const T* W, const int32_t* columns,
                    int64_t rows, int64_t kind_rows, int64_t stride, Row row, T* slots, std::vector<T>& scratch) {
  constexpr int kKinds = kKindsOf<kInputs>;
  const int64_t m = g.support;
  scratch.assign(static_cast<size_t>(m * 3 * kLanes), T(0));
  T(*acc)[3][kLanes] = reinterpret_cast<T(*)[3][kLanes]>(scratch.data());
  alignas(64) T lanes[kKinds][3][kLanes];
  for (int64_t s = 0; s < rows; ++s) {
    load_lanes<T, kInputs, kLanes>(ct, g.safe, row(s), stride, t.count, lanes);
    const int32_t* list = columns + s * (m + 1);
    const int64_t count = std::min<uint32_t>(list[0], m);
    for (int64_t j = 0; j < count; ++j) {
      const int64_t k = std::min<uint32_t>(list[1 + j], m - 1);
      for (int q = 0; q < kKinds; ++q) {
        const T w = W[(q * kind_rows + s) * m + k];
        if (w != T(0)) accumulate<T, kLanes>(acc[k], w, &lanes[q][0][0]);
      }
    }
  }
  for (int64_t f = 0; f < t.count; ++f)
    for (int64_t k = 0; k < m; ++k) {
      T* out = slots + 3 * ((t.first + f) * m + k);
      out[0] = acc[k][0][f], out[1] = acc[k][1][f], out[2] = acc[k][2][f];
    }
}

// Faces [first, first + count) of a per-face group one at a time, each valid row's cotangent into its slots.
template <typename T, int kInputs>
[[gnu::noinline]]
void face_transpose(const GroupView& g, const T* const* ct, const Task& t, T* slots) {
  constexpr int kKinds = kKindsOf<kInputs>;
  const int64_t m = g.support, rows = g.rows;
  const T* W = static_cast<const T*>(g.matrix);
  const int32_t* valid_end = g.valid + g.valid_count;
  const int32_t* o = std::lower_bound(g.valid, valid_end, t.first * rows);
  std::fill(slots + 3 * t.first * m, slots + 3 * (t.first + t.count) * m, T(0));
  for (; o < valid_end && *o < (t.first + t.count) * rows; ++o) {
    const int64_t face = *o / rows, r = *o % rows, out = g.out_offset + (o - g.valid);
    T* s = slots + 3 * face * m;
    T kinds[3][3][1];  // (kind, x y z, one lane)
    // Values; du, dv's cotangents, or with normals the normal's cotangent and du, turned into them.
    const int sources[3] = {0, kInputs == 3 ? 3 : 1, kInputs == 3 ? 1 : 2};
    for (int q = 0; q < kKinds; ++q)
      for (int c = 0; c < 3; ++c) kinds[q][c][0] = ct[sources[q]][3 * out + c];
    if constexpr (kInputs == 3) {
      const T dv[3][1] = {{ct[2][3 * out]}, {ct[2][3 * out + 1]}, {ct[2][3 * out + 2]}};
      normal_cotangents<T, 1>(kinds[1], kinds[2], dv, g.safe);
    }
    for (int q = 0; q < kKinds; ++q) {
      const T c[3] = {kinds[q][0][0], kinds[q][1][0], kinds[q][2][0]};
      const T* w = W + ((static_cast<int64_t>(g.bank_index[face]) * kKinds + q) * rows + r) * m;
      for (int64_t k = 0; k < m; ++k) {
        s[3 * k] += w[k] * c[0];
        s[3 * k + 1] += w[k] * c[1];
        s[3 * k + 2] += w[k] * c[2];
      }
    }
  }
}

// target[c * kTargetStride + l] += w * x[c][l], l < kBlockLanes (explicit vectors, as accumulate).
template <typename T, int kBlockLanes, int kTargetStride>
inline void accumulate_into(T* target, T w, const T (*x)[kBlockLanes]) {
  typedef T Vector __attribute__((vector_size(kVectorBytes)));
  constexpr int kPerVector = kVectorBytes / sizeof(T);
  for (int c = 0; c < 3; ++c)
    for (int h = 0; h < kBlockLanes; h += kPerVector) {
      Vector sum, lanes;
      __builtin_memcpy(&sum, target + c * kTargetStride + h, sizeof(Vector));
      __builtin_memcpy(&lanes, x[c] + h, sizeof(Vector));
      sum += w * lanes;
      __builtin_memcpy(target + c * kTargetStride + h, &sum, sizeof(Vector));
    }
}

// Faces [first, first + count) of a separable shared group (see separable_chunk) in SIMD lanes, transposed:
// per run of rows (i, j) with one j (rows are j-major), their cotangents in lanes (du', dv' turned back by
// J^T), then per a, in registers, C_a = sum_i X_a(u_i) ct_p + X_a'(u_i) ct_du' and D_a = sum_i X_a(u_i) ct_dv'
// (the cotangents of A_a and B_a), and the slots of P_ab get Y_b(v_j) C_a + Y_b'(v_j) D_a. Pairs (a, b)
// without a column get exact zeros (their factors vanish on the grid).
template <typename T, int kInputs, int kLanes>
[[gnu::noinline]]
void separable_transpose(const GroupView& g, const T* const* ct, const Task& t, T* slots, std::vector<T>& scratch) {
  constexpr int kKinds = kKindsOf<kInputs>, kBlockLanes = kRegisterLanes<T>;
  typedef T Lanes[kKinds][3][kLanes];
  const int64_t m = g.support, na = g.u_width, nb = m / na;
  scratch.assign(static_cast<size_t>(m * 3 * kLanes + g.grid * kKinds * 3 * kLanes), T(0));
  T* acc = scratch.data();  // (m, 3, kLanes)
  Lanes* run = reinterpret_cast<Lanes*>(acc + m * 3 * kLanes);  // a run's rows, at most grid
  const Factors<T> factors(g);
  const auto [X, Xu, Y, Yv, turned, j00, j01, j10, j11] = factors;
  const int64_t first = g.out_offset + t.block_start * g.rows + (t.first - t.block_start);
  const int64_t lanes_end = std::min<int64_t>(kLanes, t.count);  // lanes past the chunk's faces: never written
  for (int64_t q = 0; q < g.rows;) {
    const int64_t j = g.separable_rows[3 * q + 2];
    int64_t end = q;
    while (end < g.rows && g.separable_rows[3 * end + 2] == j && end - q < g.grid) ++end;
    for (int64_t r = q; r < end; ++r) {
      T(*lanes)[3][kLanes] = run[r - q];
      load_lanes<T, kInputs, kLanes>(ct, g.safe, first + g.separable_rows[3 * r] * t.block_faces, 1, t.count, lanes);
      if constexpr (kKinds == 3) {
        if (turned)
          for (int c = 0; c < 3; ++c)
            for (int f = 0; f < kLanes; ++f) {
              const T du = lanes[1][c][f], dv = lanes[2][c][f];
              lanes[1][c][f] = j00 * du + j01 * dv;
              lanes[2][c][f] = j10 * du + j11 * dv;
            }
      }
    }
    for (int64_t a = 0; a < na; ++a)
      for (int64_t h = 0; h < lanes_end; h += kBlockLanes) {
        alignas(64) T C[3][kBlockLanes] = {}, D[3][kBlockLanes] = {};
        for (int64_t r = q; r < end; ++r) {
          const int64_t i = g.separable_rows[3 * r + 1];
          const T(*lanes)[3][kLanes] = run[r - q];
          accumulate<T, kBlockLanes, false, kLanes>(C, X[i * na + a], &lanes[0][0][h]);
          if constexpr (kKinds == 3) {
            accumulate<T, kBlockLanes, false, kLanes>(C, Xu[i * na + a], &lanes[1][0][h]);
            accumulate<T, kBlockLanes, false, kLanes>(D, X[i * na + a], &lanes[2][0][h]);
          }
        }
        for (int64_t b = 0; b < nb; ++b) {
          T* target = acc + (a * nb + b) * 3 * kLanes + h;
          accumulate_into<T, kBlockLanes, kLanes>(target, Y[j * nb + b], C);
          if constexpr (kKinds == 3) accumulate_into<T, kBlockLanes, kLanes>(target, Yv[j * nb + b], D);
        }
      }
    q = end;
  }
  for (int64_t f = 0; f < t.count; ++f)
    for (int64_t k = 0; k < m; ++k) {
      const T* lanes = acc + k * 3 * kLanes + f;
      T* out = slots + 3 * ((t.first + f) * m + k);
      out[0] = lanes[0], out[1] = lanes[kLanes], out[2] = lanes[2 * kLanes];
    }
}

template <typename T, int kInputs>
void transpose_task(const GroupView& g, const T* const* ct, const Task& t, T* slots, std::vector<T>& scratch) {
  constexpr int kLanes = kSharedLanes<T>, kKinds = kKindsOf<kInputs>;
  if (g.shared && g.u_width) {
    separable_transpose<T, kInputs, kLanes>(g, ct, t, slots, scratch);
  } else if (g.shared) {
    const int64_t first = g.out_offset + t.block_start * g.rows + (t.first - t.block_start);
    lane_transpose<T, kInputs, kLanes>(g, ct, t, static_cast<const T*>(g.matrix), g.columns, g.rows, g.rows, 1,
                                      [&](int64_t s) { return first + s * t.block_faces; }, slots, scratch);
  } else if (t.lane_rows) {
    const int64_t matrix = g.bank_index[t.first];
    const T* W = static_cast<const T*>(g.matrix) + matrix * kKinds * g.rows * g.support;
    const int32_t* columns = g.columns + matrix * g.rows * (g.support + 1);
    lane_transpose<T, kInputs, kLanes>(g, ct, t, W, columns, t.lane_rows, g.rows, t.lane_rows,
                                      [&](int64_t s) { return g.out_offset + t.output + s; }, slots, scratch);
  } else {
    face_transpose<T, kInputs>(g, ct, t, slots);
  }
}

// Extended control points per task of the CSR sums.
constexpr int64_t kPointsPerTask = 512;

template <typename T, int kInputs>
ffi::Error transpose(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups, int64_t vertices,
                     int64_t total, T* out, int64_t out_elements) {
  constexpr int kKinds = kKindsOf<kInputs>;
  const int64_t count = static_cast<int64_t>(groups.size()) / kFields;
  // The inputs (cotangents; see kInputs), the refined gather and weights, the groups' buffers, the CSR's
  // offsets and slots.
  const int64_t head = kInputs + 2;
  if (static_cast<int64_t>(args.size()) != head + kPerGroup * count + 2)
    return ffi::Error::InvalidArgument(
        "expected the rows' cotangents, the refined gather and weights, six buffers per group and the CSR");
  const ffi::DataType dtype = sizeof(T) == 4 ? ffi::DataType::F32 : ffi::DataType::F64;
  const T* inputs[3] = {};
  int64_t frames = 0;
  if (auto e = frame_count(out_elements, 3 * vertices, frames); e.failure()) return e;
  // Per input, its rows per frame: (rows, 3), or (2, rows, 3) for du and dv.
  const int64_t widths[3] = {1, kInputs == 2 ? 2 : 1, 2};
  for (int q = 0; q < kInputs; ++q) {
    auto buffer = args.get<ffi::AnyBuffer>(q);
    if (!buffer.has_value()) return buffer.error();
    if (buffer->element_type() != dtype ||
        static_cast<int64_t>(buffer->element_count()) != frames * widths[q] * 3 * total)
      return ffi::Error::InvalidArgument("the transpose's inputs do not match the frames and rows, or the dtype");
    inputs[q] = static_cast<const T*>(buffer->untyped_data());
  }
  Refined refined;
  if (auto e = refined_view(args, kInputs, dtype, vertices, refined); e.failure()) return e;
  std::vector<GroupView> views;
  std::vector<Task> tasks;
  if (auto e = group_views<T>(args, head, groups, kKinds, dtype, views, tasks); e.failure()) return e;
  auto offsets_buffer = args.get<ffi::AnyBuffer>(head + kPerGroup * count);
  auto slots_buffer = args.get<ffi::AnyBuffer>(head + kPerGroup * count + 1);
  if (!offsets_buffer.has_value() || !slots_buffer.has_value()) return ffi::Error::InvalidArgument("bad CSR buffers");
  // Each group's first slot: its faces' supports, in group order.
  std::vector<int64_t> first_slot(count + 1, 0);
  for (int64_t i = 0; i < count; ++i) {
    if (views[i].transposed) return ffi::Error::InvalidArgument("transposes take untransposed banks");
    first_slot[i + 1] = first_slot[i] + views[i].faces * views[i].support;
  }
  const int64_t slot_count = first_slot[count], extended_count = vertices + refined.count;
  const int32_t* offsets = static_cast<const int32_t*>(offsets_buffer->untyped_data());
  const int32_t* slot_list = static_cast<const int32_t*>(slots_buffer->untyped_data());
  const int64_t listed = static_cast<int64_t>(slots_buffer->element_count());
  if (static_cast<int64_t>(offsets_buffer->element_count()) != extended_count + 1 || offsets[0] != 0 ||
      offsets[extended_count] != listed || (listed && !slot_count))
    return ffi::Error::InvalidArgument("the CSR's offsets do not match the extended control points and slots");
  std::vector<T> slots(static_cast<size_t>(frames * 3 * slot_count));
  const int64_t task_count = static_cast<int64_t>(tasks.size());
  parallel<T>(pool, task_count * frames, [&](int64_t i, std::vector<T>& scratch) {
    const Task& t = tasks[i / frames];
    const int64_t f = i % frames;
    const int64_t rows = 3 * total;  // one kind's values in a frame
    const T* frame_ct[4] = {inputs[0] + f * rows, nullptr, nullptr, nullptr};
    if constexpr (kInputs == 2) frame_ct[1] = inputs[1] + 2 * f * rows;
    if constexpr (kInputs == 3) frame_ct[1] = inputs[2] + 2 * f * rows, frame_ct[3] = inputs[1] + f * rows;
    if constexpr (kInputs > 1) frame_ct[2] = frame_ct[1] + rows;
    transpose_task<T, kInputs>(views[t.group], frame_ct, t, slots.data() + 3 * (f * slot_count + first_slot[t.group]),
                              scratch);
  });
  // The refined vertices' cotangents, per frame, until they are passed back.
  std::vector<T> refined_ct(static_cast<size_t>(frames * 3 * refined.count));
  const int64_t point_tasks = (extended_count + kPointsPerTask - 1) / kPointsPerTask;
  parallel<T>(pool, point_tasks * frames, [&](int64_t i, std::vector<T>&) {
    const int64_t f = i % frames, begin = (i / frames) * kPointsPerTask;
    const T* s = slots.data() + f * 3 * slot_count;
    for (int64_t j = begin; j < std::min(begin + kPointsPerTask, extended_count); ++j) {
      T sum[3] = {};
      // The CSR is built per layout (native._transposed_gather), not checked per call: clamped offsets and
      // unsigned minima make a bad one give wrong sums, never a read outside the buffers.
      const int64_t from = std::clamp<int64_t>(offsets[j], 0, listed), to = std::clamp<int64_t>(offsets[j + 1], from, listed);
      for (int64_t e = from; e < to; ++e) {
        const int64_t slot = std::min<uint32_t>(slot_list[e], slot_count - 1);
        for (int c = 0; c < 3; ++c) sum[c] += s[3 * slot + c];
      }
      T* x = j < vertices ? out + 3 * (f * vertices + j) : refined_ct.data() + 3 * (f * refined.count + j - vertices);
      std::copy(sum, sum + 3, x);
    }
  });
  if (refined.count) {
    const T* weight = static_cast<const T*>(refined.weights);
    parallel<T>(pool, frames, [&](int64_t f, std::vector<T>&) {
      auto row = [&](int64_t j) {
        return j < vertices ? out + 3 * (f * vertices + j) : refined_ct.data() + 3 * (f * refined.count + j - vertices);
      };
      for (int64_t r = refined.count - 1; r >= 0; --r) {  // a refined vertex gathers only points before it
        const T* x = row(vertices + r);
        for (int64_t k = 0; k < refined.width; ++k) {
          T* target = row(refined.gather[r * refined.width + k]);
          const T w = weight[r * refined.width + k];
          for (int c = 0; c < 3; ++c) target[c] += w * x[c];
        }
      }
    }, 1);
  }
  return ffi::Error::Success();
}

template <int kMode>
ffi::Error dispatch(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups, int64_t vertices,
                    int64_t total, ffi::Result<ffi::AnyBuffer> points, ffi::Result<ffi::AnyBuffer> second) {
  void* s = kDerived<kMode> ? second->untyped_data() : nullptr;
  const int64_t second_elements = kDerived<kMode> ? static_cast<int64_t>(second->element_count()) : 0;
  const int64_t point_elements = static_cast<int64_t>(points->element_count());
  if (kDerived<kMode> && second->element_type() != points->element_type())
    return ffi::Error::InvalidArgument("outputs must have one dtype");
  switch (points->element_type()) {
#if SUBDIV_JAX_FLOAT_BITS != 64
    case ffi::DataType::F32:
      return evaluate<float, kMode>(pool, args, groups, vertices, total, static_cast<float*>(points->untyped_data()),
                                    static_cast<float*>(s), second_elements, point_elements);
#endif
#if SUBDIV_JAX_FLOAT_BITS != 32
    case ffi::DataType::F64:
      return evaluate<double, kMode>(pool, args, groups, vertices, total,
                                     static_cast<double*>(points->untyped_data()), static_cast<double*>(s),
                                     second_elements, point_elements);
#endif
    default:
      return ffi::Error::InvalidArgument(kDtypes);
  }
}

ffi::Error points_and_normals(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups,
                              int64_t vertices, int64_t rows, ffi::Result<ffi::AnyBuffer> points,
                              ffi::Result<ffi::AnyBuffer> normals) {
  return dispatch<kNormalsMode>(pool, args, groups, vertices, rows, points, normals);
}

ffi::Error points_and_derivatives(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups,
                                  int64_t vertices, int64_t rows, ffi::Result<ffi::AnyBuffer> points,
                                  ffi::Result<ffi::AnyBuffer> derivatives) {
  return dispatch<kDerivativesMode>(pool, args, groups, vertices, rows, points, derivatives);
}

ffi::Error points_only(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups,
                       int64_t vertices, int64_t rows, ffi::Result<ffi::AnyBuffer> points) {
  return dispatch<kPointsMode>(pool, args, groups, vertices, rows, points, points);
}

ffi::Error transposed(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::Span<const int64_t> groups,
                      int64_t vertices, int64_t rows, int64_t kinds, ffi::Result<ffi::AnyBuffer> out) {
  const int64_t elements = static_cast<int64_t>(out->element_count());
  const bool single = out->element_type() == ffi::DataType::F32;
  if ((single ? SUBDIV_JAX_FLOAT_BITS == 64 : SUBDIV_JAX_FLOAT_BITS == 32 || out->element_type() != ffi::DataType::F64))
    return ffi::Error::InvalidArgument(kDtypes);
  if (kinds < 1 || kinds > 3) return ffi::Error::InvalidArgument("a transpose takes 1, 2 or 3 inputs");
#if SUBDIV_JAX_FLOAT_BITS != 32
  if (!single) {
    double* x = static_cast<double*>(out->untyped_data());
    return kinds == 1   ? transpose<double, 1>(pool, args, groups, vertices, rows, x, elements)
           : kinds == 2 ? transpose<double, 2>(pool, args, groups, vertices, rows, x, elements)
                        : transpose<double, 3>(pool, args, groups, vertices, rows, x, elements);
  }
#endif
#if SUBDIV_JAX_FLOAT_BITS != 64
  float* x = static_cast<float*>(out->untyped_data());
  return kinds == 1   ? transpose<float, 1>(pool, args, groups, vertices, rows, x, elements)
         : kinds == 2 ? transpose<float, 2>(pool, args, groups, vertices, rows, x, elements)
                      : transpose<float, 3>(pool, args, groups, vertices, rows, x, elements);
#else
  return ffi::Error::InvalidArgument(kDtypes);  // (not reached)
#endif
}

}  // namespace

// The vector width this build runs (what native resolved to), for reports, and its float bits (0: both).
extern "C" const int subdiv_jax_vector_bytes = kVectorBytes;
extern "C" const int subdiv_jax_float_bits = SUBDIV_JAX_FLOAT_BITS;

#define SUBDIV_JAX_BIND ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().RemainingArgs().Attr<ffi::Span<const int64_t>>("groups") \
    .Attr<int64_t>("vertices").Attr<int64_t>("rows")

XLA_FFI_DEFINE_HANDLER_SYMBOL(SubdivPointsAndNormals, points_and_normals,
                              SUBDIV_JAX_BIND.Ret<ffi::AnyBuffer>().Ret<ffi::AnyBuffer>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(SubdivPointsAndDerivatives, points_and_derivatives,
                              SUBDIV_JAX_BIND.Ret<ffi::AnyBuffer>().Ret<ffi::AnyBuffer>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(SubdivPoints, points_only, SUBDIV_JAX_BIND.Ret<ffi::AnyBuffer>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(SubdivTranspose, transposed, SUBDIV_JAX_BIND.Attr<int64_t>("kinds").Ret<ffi::AnyBuffer>());
