// jaxface native apply kernel: vertices (n, V, 3) = base + W D_t, optionally followed by the
// per-frame rigid head motion R_t p + t_t, written interleaved (x, y, z per vertex) in one
// pass. XLA:CPU runs the same work as a GEMM with a (3 T, V) result and a separate
// single-threaded interleave; this kernel keeps a 16-vertex panel of the operator in registers
// for two frames at a time and interleaves in registers before the store, so the output is
// written once, in its final layout, by every thread.
//
// Built at first use by jaxface.deform.native (c++ -O3 -march=native, linked with
// jaxface/solve/admm.cc), registered as XLA FFI targets:
//   jaxface_deform_buffer: writes the result into a donated (Tb, V, 3) buffer (aliased)
//   jaxface_deform_host:   writes rows [0, n) to a host address given as an operand (the
//                          caller's numpy array; used on the CPU only)
//   jaxface_blend_host:    the same, plus a blendshape solve's B w_t (the deltas in the same
//                          16-vertex panels) summed in the same accumulators
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "xla/ffi/api/ffi.h"

#if !defined(__AVX2__) || !defined(__FMA__)
// The register tiling assumes 256-bit vectors with FMA; GCC lowers them onto narrower units
// 10-40x slower than XLA (measured on SSE2-only x86-64), so other CPUs use the XLA path.
#error "the jaxface native kernel needs x86-64 with AVX2 and FMA"
#endif
#include <immintrin.h>

namespace ffi = xla::ffi;

namespace {

typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4)));

inline v8 load(const float* p) { return *reinterpret_cast<const v8u*>(p); }

// 8 vertices: x, y, z vectors -> 24 interleaved floats (nv <= 8 of them written)
inline void store3(float* o, v8 x, v8 y, v8 z, int nv) {
  if (nv == 8) {
    __m256 X = (__m256)x, Y = (__m256)y, Z = (__m256)z;
    __m256 px = _mm256_permutevar8x32_ps(X, _mm256_setr_epi32(0, 0, 0, 1, 0, 0, 2, 0));
    __m256 py = _mm256_permutevar8x32_ps(Y, _mm256_setr_epi32(0, 0, 0, 0, 1, 0, 0, 2));
    __m256 pz = _mm256_permutevar8x32_ps(Z, _mm256_setr_epi32(0, 0, 0, 0, 0, 1, 0, 0));
    __m256 o0 = _mm256_blend_ps(_mm256_blend_ps(px, py, 0x92), pz, 0x24);
    px = _mm256_permutevar8x32_ps(X, _mm256_setr_epi32(0, 3, 0, 0, 4, 0, 0, 5));
    py = _mm256_permutevar8x32_ps(Y, _mm256_setr_epi32(0, 0, 3, 0, 0, 4, 0, 0));
    pz = _mm256_permutevar8x32_ps(Z, _mm256_setr_epi32(2, 0, 0, 3, 0, 0, 4, 0));
    __m256 o1 = _mm256_blend_ps(_mm256_blend_ps(pz, px, 0x92), py, 0x24);
    px = _mm256_permutevar8x32_ps(X, _mm256_setr_epi32(0, 0, 6, 0, 0, 7, 0, 0));
    py = _mm256_permutevar8x32_ps(Y, _mm256_setr_epi32(5, 0, 0, 6, 0, 0, 7, 0));
    pz = _mm256_permutevar8x32_ps(Z, _mm256_setr_epi32(0, 5, 0, 0, 6, 0, 0, 7));
    __m256 o2 = _mm256_blend_ps(_mm256_blend_ps(py, pz, 0x92), px, 0x24);
    _mm256_storeu_ps(o, o0);
    _mm256_storeu_ps(o + 8, o1);
    _mm256_storeu_ps(o + 16, o2);
    return;
  }
  for (int i = 0; i < nv; ++i) {
    o[3 * i] = x[i];
    o[3 * i + 1] = y[i];
    o[3 * i + 2] = z[i];
  }
}

struct Job {
  const float* Wp;  // (P, M, 16): 16-vertex panels of the operator, zero padded
  const float* bp;  // (P, 3, 16): base positions, same panels
  const float* D;   // (n, M, 3): marker motion per frame
  const float* R;   // (n, 3, 3) head rotation or null
  const float* tr;  // (n, 3) head translation or null
  float* out;       // (n, V, 3)
  int64_t M, V, P;
  const float* Bp = nullptr;  // (P, K, 3, 16): blendshape deltas in the same panels, or null
  const float* w = nullptr;   // (n, K): blendshape weights per frame
  int64_t K = 0;
};

struct Acc {
  v8 x0, x1, y0, y1, z0, z1;
};

// a += s * (x, y, z) of one blendshape's panel b (3 x 16 floats) for one frame's weight s
__attribute__((always_inline)) inline void blend(Acc& a, const float* b, float s) {
  a.x0 += load(b) * s;
  a.x1 += load(b + 8) * s;
  a.y0 += load(b + 16) * s;
  a.y1 += load(b + 24) * s;
  a.z0 += load(b + 32) * s;
  a.z1 += load(b + 40) * s;
}

// a += (w0, w1) * e for the x, y, z of one marker motion e (one frame, 16 vertices)
__attribute__((always_inline)) inline void accumulate(Acc& a, v8 w0, v8 w1, const float* e) {
  a.x0 += w0 * e[0];
  a.x1 += w1 * e[0];
  a.y0 += w0 * e[1];
  a.y1 += w1 * e[1];
  a.z0 += w0 * e[2];
  a.z1 += w1 * e[2];
}

inline void finish(const Job& j, int64_t t, int64_t p, Acc a) {
  if (j.R != nullptr) {
    const float* r = j.R + 9 * t;
    const float* s = j.tr + 3 * t;
    Acc b;
    b.x0 = r[0] * a.x0 + r[1] * a.y0 + r[2] * a.z0 + s[0];
    b.x1 = r[0] * a.x1 + r[1] * a.y1 + r[2] * a.z1 + s[0];
    b.y0 = r[3] * a.x0 + r[4] * a.y0 + r[5] * a.z0 + s[1];
    b.y1 = r[3] * a.x1 + r[4] * a.y1 + r[5] * a.z1 + s[1];
    b.z0 = r[6] * a.x0 + r[7] * a.y0 + r[8] * a.z0 + s[2];
    b.z1 = r[6] * a.x1 + r[7] * a.y1 + r[8] * a.z1 + s[2];
    a = b;
  }
  const int64_t v = p * 16;
  const int nv = static_cast<int>(std::min<int64_t>(16, j.V - v));
  float* o = j.out + (t * j.V + v) * 3;
  store3(o, a.x0, a.y0, a.z0, std::min(nv, 8));
  if (nv > 8) store3(o + 24, a.x1, a.y1, a.z1, nv - 8);
}

// frames [t0, t1): tiles of 64 frames x 32 panels (the tile's operator panels stay in L2;
// 16 panels with blendshapes, whose panels are K x 48 floats), two frames per register tile
// (12 accumulators); a shape whose weight is zero in both frames adds nothing and is skipped
// (a solve's sparsity leaves about half the weights at zero)
void run_range(const Job& j, int64_t t0, int64_t t1) {
  const int64_t M = j.M, P = j.P, K = j.K, PB = K ? 16 : 32, TB = 64;
  std::vector<int32_t> used(K);
  for (int64_t pb = 0; pb < P; pb += PB) {
    const int64_t pe = std::min(pb + PB, P);
    for (int64_t tb = t0; tb < t1; tb += TB) {
      const int64_t te = std::min(tb + TB, t1);
      for (int64_t t = tb; t < te; t += 2) {
        const bool two = t + 1 < te;
        const float* d0 = j.D + t * M * 3;
        const float* d1 = two ? d0 + M * 3 : d0;
        const float* s0 = j.w + t * K;
        const float* s1 = two ? s0 + K : s0;
        int64_t nk = 0;
        for (int64_t k = 0; k < K; ++k)
          if (s0[k] != 0.0f || s1[k] != 0.0f) used[nk++] = static_cast<int32_t>(k);
        for (int64_t p = pb; p < pe; ++p) {
          const float* w = j.Wp + p * M * 16;
          const float* b = j.bp + p * 48;
          Acc a{load(b), load(b + 8), load(b + 16), load(b + 24), load(b + 32), load(b + 40)};
          Acc c = a;
          for (int64_t m = 0; m < M; ++m) {
            const v8 w0 = load(w + 16 * m), w1 = load(w + 16 * m + 8);
            accumulate(a, w0, w1, d0 + 3 * m);
            accumulate(c, w0, w1, d1 + 3 * m);
          }
          // + B w: the panel's deltas of the shapes in use, shared by the two frames
          const float* bp = j.Bp + p * K * 48;
          for (int64_t i = 0; i < nk; ++i) {
            const int64_t k = used[i];
            blend(a, bp + k * 48, s0[k]);
            blend(c, bp + k * 48, s1[k]);
          }
          finish(j, t, p, a);
          if (two) finish(j, t + 1, p, c);
        }
      }
    }
  }
}

void run(const Job& j, int64_t n, int nthreads) {
  nthreads = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(nthreads, n / 8)));
  std::vector<std::thread> pool;
  for (int i = 1; i < nthreads; ++i)
    pool.emplace_back(run_range, std::cref(j), n * i / nthreads, n * (i + 1) / nthreads);
  run_range(j, 0, n / nthreads);
  for (auto& th : pool) th.join();
}

ffi::Error check(const Job& j, ffi::Buffer<ffi::F32>& wp, ffi::Buffer<ffi::F32>& bp,
                 ffi::Buffer<ffi::F32>& d, ffi::Buffer<ffi::F32>& R, ffi::Buffer<ffi::F32>& tr,
                 int64_t n, int64_t rows) {
  auto wd = wp.dimensions(), bd = bp.dimensions(), dd = d.dimensions();
  if (wd.size() != 3 || wd[2] != 16 || bd.size() != 3 || bd[0] != wd[0] || bd[1] != 3 ||
      bd[2] != 16 || dd.size() != 3 || dd[1] != wd[1] || dd[2] != 3 || wd[0] * 16 < j.V ||
      (wd[0] - 1) * 16 >= j.V)
    return ffi::Error::InvalidArgument("jaxface_deform: operand shapes do not agree");
  if (n < 0 || n > dd[0] || n > rows)
    return ffi::Error::InvalidArgument("jaxface_deform: frame count out of range");
  if (j.R != nullptr && (R.dimensions().size() != 3 || R.dimensions()[0] < n ||
                         tr.dimensions().size() != 2 || tr.dimensions()[0] < n))
    return ffi::Error::InvalidArgument("jaxface_deform: head motion shorter than the take");
  return ffi::Error::Success();
}

ffi::Error DeformBuffer(ffi::Buffer<ffi::F32> buf, ffi::Buffer<ffi::F32> wp,
                        ffi::Buffer<ffi::F32> bp, ffi::Buffer<ffi::F32> d,
                        ffi::Buffer<ffi::S32> n, ffi::Buffer<ffi::F32> R,
                        ffi::Buffer<ffi::F32> tr, ffi::ResultBuffer<ffi::F32> out,
                        int32_t head, int32_t nthreads) {
  auto od = out->dimensions();
  if (od.size() != 3 || od[2] != 3)
    return ffi::Error::InvalidArgument("jaxface_deform: output must be (T, V, 3)");
  const int64_t nn = n.typed_data()[0];
  Job j{wp.typed_data(), bp.typed_data(), d.typed_data(), head ? R.typed_data() : nullptr,
        head ? tr.typed_data() : nullptr, out->typed_data(), wp.dimensions()[1], od[1],
        wp.dimensions()[0]};
  if (auto e = check(j, wp, bp, d, R, tr, nn, od[0]); e.failure()) return e;
  if (out->typed_data() != buf.typed_data())  // not aliased: keep the rows beyond n
    std::memcpy(out->typed_data(), buf.typed_data(), buf.size_bytes());
  run(j, nn, nthreads);
  return ffi::Error::Success();
}

// What the host targets share: the destination's address (low word, high word, rows) decoded
// into the Job, and the Job checked; `name` starts the messages.
ffi::Error host_job(const char* name, ffi::Buffer<ffi::F32>& wp, ffi::Buffer<ffi::F32>& bp,
                    ffi::Buffer<ffi::F32>& d, ffi::Buffer<ffi::F32>& R, ffi::Buffer<ffi::F32>& tr,
                    ffi::Buffer<ffi::U32>& dst, bool head, int64_t n_vertices, int64_t nn,
                    Job& j) {
  if (dst.element_count() != 3)
    return ffi::Error::InvalidArgument(std::string(name) + ": destination must be (3,) uint32");
  const uint32_t* a = dst.typed_data();
  const uintptr_t addr = (static_cast<uintptr_t>(a[1]) << 32) | a[0];
  if (addr == 0) return ffi::Error::InvalidArgument(std::string(name) + ": null destination");
  j = Job{wp.typed_data(), bp.typed_data(), d.typed_data(), head ? R.typed_data() : nullptr,
          head ? tr.typed_data() : nullptr, reinterpret_cast<float*>(addr), wp.dimensions()[1],
          n_vertices, wp.dimensions()[0]};
  return check(j, wp, bp, d, R, tr, nn, static_cast<int64_t>(a[2]));
}

ffi::Error DeformHost(ffi::Buffer<ffi::F32> wp, ffi::Buffer<ffi::F32> bp,
                      ffi::Buffer<ffi::F32> d, ffi::Buffer<ffi::S32> n,
                      ffi::Buffer<ffi::F32> R, ffi::Buffer<ffi::F32> tr,
                      ffi::Buffer<ffi::U32> dst, ffi::ResultBuffer<ffi::S32> done, int32_t head,
                      int32_t nthreads, int64_t n_vertices) {
  const int64_t nn = n.typed_data()[0];
  Job j{};
  if (auto e = host_job("jaxface_deform_host", wp, bp, d, R, tr, dst, head, n_vertices, nn, j);
      e.failure())
    return e;
  run(j, nn, nthreads);
  done->typed_data()[0] = static_cast<int32_t>(nn);
  return ffi::Error::Success();
}

// DeformHost plus the blendshapes of a solve: rows [0, n) of the host array <- base + W D_t
// + B w_t, in one pass (no second pass of a GEMM over the written vertices).
ffi::Error BlendHost(ffi::Buffer<ffi::F32> wp, ffi::Buffer<ffi::F32> bp,
                     ffi::Buffer<ffi::F32> d, ffi::Buffer<ffi::S32> n,
                     ffi::Buffer<ffi::F32> R, ffi::Buffer<ffi::F32> tr,
                     ffi::Buffer<ffi::F32> bsp, ffi::Buffer<ffi::F32> w,
                     ffi::Buffer<ffi::U32> dst, ffi::ResultBuffer<ffi::S32> done,
                     int32_t nthreads, int64_t n_vertices) {
  const int64_t nn = n.typed_data()[0];
  Job j{};
  if (auto e = host_job("jaxface_blend_host", wp, bp, d, R, tr, dst, false, n_vertices, nn, j);
      e.failure())
    return e;
  auto sd = bsp.dimensions(), wd = w.dimensions();
  if (sd.size() != 4 || sd[0] != j.P || sd[2] != 3 || sd[3] != 16 || wd.size() != 2 ||
      wd[1] != sd[1] || wd[0] < nn)
    return ffi::Error::InvalidArgument("jaxface_blend_host: blendshape operands do not agree");
  j.Bp = bsp.typed_data();
  j.w = w.typed_data();
  j.K = sd[1];
  run(j, nn, nthreads);
  done->typed_data()[0] = static_cast<int32_t>(nn);
  return ffi::Error::Success();
}

// The per-frame cross map with the linear kernel phi(s) = -s (the default cross kernel):
//   D[t, m] = sum_i (phi(|an_tm - cn_i| ks) - phi0[m, i]) lam[i] + (a_tm - a0_m) s lin
// with an = (a - shift) s; exactly zero for a marker at its neutral position. XLA computes it
// as an (S, M, M) elementwise pass plus a dot with 3 columns on one thread; here every frame is
// one pass over the M centres, vectorised over them, on every core.
struct Cross {
  const float *A, *a0, *shift, *cn, *phi0, *lam, *lin;
  float inv_scale, ks;
  float* D;
  int64_t M;
};

inline float hsum(v8 v) {
  return ((v[0] + v[4]) + (v[1] + v[5])) + ((v[2] + v[6]) + (v[3] + v[7]));
}

void cross_range(const Cross& c, int64_t t0, int64_t t1) {
  const int64_t M = c.M, Mp = (M + 7) / 8 * 8;
  // the centres, their coefficients and phi0 as zero-padded structure-of-arrays rows of Mp
  // (a padded centre has lam = 0, so it adds nothing)
  std::vector<float> buf(static_cast<size_t>(6 * Mp + M * Mp), 0.0f);
  float *cx = buf.data(), *cy = cx + Mp, *cz = cy + Mp, *lx = cz + Mp, *ly = lx + Mp,
        *lz = ly + Mp, *p0 = lz + Mp;
  for (int64_t i = 0; i < M; ++i) {
    cx[i] = c.cn[3 * i];
    cy[i] = c.cn[3 * i + 1];
    cz[i] = c.cn[3 * i + 2];
    lx[i] = c.lam[3 * i];
    ly[i] = c.lam[3 * i + 1];
    lz[i] = c.lam[3 * i + 2];
    for (int64_t k = 0; k < M; ++k) p0[k * Mp + i] = c.phi0[k * M + i];
  }
  const v8 ks = v8{} + c.ks;
  for (int64_t t = t0; t < t1; ++t) {
    for (int64_t m = 0; m < M; ++m) {
      const float* a = c.A + (t * M + m) * 3;
      const float* z = c.a0 + m * 3;
      float* d = c.D + (t * M + m) * 3;
      if (a[0] == z[0] && a[1] == z[1] && a[2] == z[2]) {
        d[0] = d[1] = d[2] = 0.0f;
        continue;
      }
      const v8 ax = v8{} + (a[0] - c.shift[0]) * c.inv_scale;
      const v8 ay = v8{} + (a[1] - c.shift[1]) * c.inv_scale;
      const v8 az = v8{} + (a[2] - c.shift[2]) * c.inv_scale;
      const float* q = p0 + m * Mp;
      v8 sx{}, sy{}, sz{};
      for (int64_t i = 0; i < Mp; i += 8) {
        const v8 dx = ax - load(cx + i), dy = ay - load(cy + i), dz = az - load(cz + i);
        const v8 r = (v8)_mm256_sqrt_ps((__m256)(dx * dx + dy * dy + dz * dz));
        const v8 f = -(r * ks) - load(q + i);
        sx += f * load(lx + i);
        sy += f * load(ly + i);
        sz += f * load(lz + i);
      }
      const float ux = (a[0] - z[0]) * c.inv_scale, uy = (a[1] - z[1]) * c.inv_scale,
                  uz = (a[2] - z[2]) * c.inv_scale;
      d[0] = hsum(sx) + ux * c.lin[0] + uy * c.lin[3] + uz * c.lin[6];
      d[1] = hsum(sy) + ux * c.lin[1] + uy * c.lin[4] + uz * c.lin[7];
      d[2] = hsum(sz) + ux * c.lin[2] + uy * c.lin[5] + uz * c.lin[8];
    }
  }
}

ffi::Error CrossLinear(ffi::Buffer<ffi::F32> A, ffi::Buffer<ffi::F32> a0,
                       ffi::Buffer<ffi::F32> shift, ffi::Buffer<ffi::F32> inv_scale,
                       ffi::Buffer<ffi::F32> cn, ffi::Buffer<ffi::F32> phi0,
                       ffi::Buffer<ffi::F32> lam, ffi::Buffer<ffi::F32> lin,
                       ffi::Buffer<ffi::F32> kscale, ffi::Buffer<ffi::S32> n,
                       ffi::ResultBuffer<ffi::F32> D, int32_t nthreads) {
  auto ad = A.dimensions();
  if (ad.size() != 3 || ad[2] != 3 || a0.element_count() != static_cast<size_t>(3 * ad[1]) ||
      cn.element_count() != a0.element_count() || lam.element_count() != a0.element_count() ||
      phi0.element_count() != static_cast<size_t>(ad[1] * ad[1]) || lin.element_count() != 9 ||
      shift.element_count() != 3)
    return ffi::Error::InvalidArgument("jaxface_cross_linear: operand shapes do not agree");
  const int64_t T = ad[0], nn = std::min<int64_t>(n.typed_data()[0], T);
  Cross c{A.typed_data(), a0.typed_data(), shift.typed_data(), cn.typed_data(),
          phi0.typed_data(), lam.typed_data(), lin.typed_data(), inv_scale.typed_data()[0],
          kscale.typed_data()[0], D->typed_data(), ad[1]};
  std::fill(c.D + nn * ad[1] * 3, c.D + T * ad[1] * 3, 0.0f);  // rows >= n: zero, like XLA
  const int k = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(nthreads, nn / 64)));
  std::vector<std::thread> pool;
  for (int i = 1; i < k; ++i)
    pool.emplace_back(cross_range, std::cref(c), nn * i / k, nn * (i + 1) / k);
  cross_range(c, 0, nn / k);
  for (auto& th : pool) th.join();
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceCrossLinear, CrossLinear,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()  // A
                                  .Arg<ffi::Buffer<ffi::F32>>()  // a0
                                  .Arg<ffi::Buffer<ffi::F32>>()  // shift
                                  .Arg<ffi::Buffer<ffi::F32>>()  // inv_scale
                                  .Arg<ffi::Buffer<ffi::F32>>()  // centres (normalised)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // phi0
                                  .Arg<ffi::Buffer<ffi::F32>>()  // lam
                                  .Arg<ffi::Buffer<ffi::F32>>()  // lin
                                  .Arg<ffi::Buffer<ffi::F32>>()  // kscale
                                  .Arg<ffi::Buffer<ffi::S32>>()  // n
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int32_t>("nthreads"));

// The operands DeformBuffer and DeformHost share, in their order: the packed operator, the
// packed base, the motion D, the frame count n, and the head motion R, tr.
template <typename Binding>
auto deform_operands(Binding b) {
  return std::move(b)
      .template Arg<ffi::Buffer<ffi::F32>>()        // wp
      .template Arg<ffi::Buffer<ffi::F32>>()        // bp
      .template Arg<ffi::Buffer<ffi::F32>>()        // d
      .template Arg<ffi::Buffer<ffi::S32>>()        // n
      .template Arg<ffi::Buffer<ffi::F32>>()        // R
      .template Arg<ffi::Buffer<ffi::F32>>();       // tr
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceDeformBuffer, DeformBuffer,
                              deform_operands(ffi::Ffi::Bind().Arg<ffi::Buffer<ffi::F32>>())  // buf
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int32_t>("head")
                                  .Attr<int32_t>("nthreads"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceDeformHost, DeformHost,
                              deform_operands(ffi::Ffi::Bind())
                                  .Arg<ffi::Buffer<ffi::U32>>()  // dst: address and rows
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Attr<int32_t>("head")
                                  .Attr<int32_t>("nthreads")
                                  .Attr<int64_t>("n_vertices"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceBlendHost, BlendHost,
                              deform_operands(ffi::Ffi::Bind())
                                  .Arg<ffi::Buffer<ffi::F32>>()  // blendshape panels
                                  .Arg<ffi::Buffer<ffi::F32>>()  // weights
                                  .Arg<ffi::Buffer<ffi::U32>>()  // dst: address and rows
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Attr<int32_t>("nthreads")
                                  .Attr<int64_t>("n_vertices"));
