// jaxface native apply kernel: vertices (n, V, 3) = base + W D_t, optionally followed by the
// per-frame rigid head motion R_t p + t_t, written interleaved (x, y, z per vertex) in one
// pass. XLA:CPU runs the same work as a GEMM with a (3 T, V) result and a separate
// single-threaded interleave; this kernel keeps a 16-vertex panel of the operator in registers
// for two frames at a time and interleaves in registers before the store, so the output is
// written once, in its final layout, by every thread.
//
// Built at first use by jaxface.native (c++ -O3 -march=native), registered as XLA FFI targets:
//   jaxface_deform_buffer: writes the result into a donated (Tb, V, 3) buffer (aliased)
//   jaxface_deform_host:   writes rows [0, n) to a host address given as an operand (the
//                          caller's numpy array; used on the CPU only)
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <thread>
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
};

struct Acc {
  v8 x0, x1, y0, y1, z0, z1;
};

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

// frames [t0, t1): tiles of 64 frames x 32 panels (the tile's operator panels stay in L2),
// two frames per register tile (12 accumulators)
void run_range(const Job& j, int64_t t0, int64_t t1) {
  const int64_t M = j.M, P = j.P, PB = 32, TB = 64;
  for (int64_t pb = 0; pb < P; pb += PB) {
    const int64_t pe = std::min(pb + PB, P);
    for (int64_t tb = t0; tb < t1; tb += TB) {
      const int64_t te = std::min(tb + TB, t1);
      for (int64_t t = tb; t < te; t += 2) {
        const bool two = t + 1 < te;
        const float* d0 = j.D + t * M * 3;
        const float* d1 = two ? d0 + M * 3 : d0;
        for (int64_t p = pb; p < pe; ++p) {
          const float* w = j.Wp + p * M * 16;
          const float* b = j.bp + p * 48;
          Acc a{load(b), load(b + 8), load(b + 16), load(b + 24), load(b + 32), load(b + 40)};
          Acc c = a;
          for (int64_t m = 0; m < M; ++m) {
            const v8 w0 = load(w + 16 * m), w1 = load(w + 16 * m + 8);
            const float* e0 = d0 + 3 * m;
            const float* e1 = d1 + 3 * m;
            a.x0 += w0 * e0[0];
            a.x1 += w1 * e0[0];
            a.y0 += w0 * e0[1];
            a.y1 += w1 * e0[1];
            a.z0 += w0 * e0[2];
            a.z1 += w1 * e0[2];
            c.x0 += w0 * e1[0];
            c.x1 += w1 * e1[0];
            c.y0 += w0 * e1[1];
            c.y1 += w1 * e1[1];
            c.z0 += w0 * e1[2];
            c.z1 += w1 * e1[2];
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

ffi::Error DeformHost(ffi::Buffer<ffi::F32> wp, ffi::Buffer<ffi::F32> bp,
                      ffi::Buffer<ffi::F32> d, ffi::Buffer<ffi::S32> n,
                      ffi::Buffer<ffi::F32> R, ffi::Buffer<ffi::F32> tr,
                      ffi::Buffer<ffi::U32> dst, ffi::ResultBuffer<ffi::S32> done, int32_t head,
                      int32_t nthreads, int64_t n_vertices) {
  const int64_t nn = n.typed_data()[0];
  if (dst.element_count() != 3)
    return ffi::Error::InvalidArgument("jaxface_deform_host: destination must be (3,) uint32");
  const uint32_t* a = dst.typed_data();  // address low, high word; rows
  const uintptr_t addr = (static_cast<uintptr_t>(a[1]) << 32) | a[0];
  Job j{wp.typed_data(), bp.typed_data(), d.typed_data(), head ? R.typed_data() : nullptr,
        head ? tr.typed_data() : nullptr, reinterpret_cast<float*>(addr), wp.dimensions()[1],
        n_vertices, wp.dimensions()[0]};
  if (addr == 0) return ffi::Error::InvalidArgument("jaxface_deform_host: null destination");
  if (auto e = check(j, wp, bp, d, R, tr, nn, static_cast<int64_t>(a[2])); e.failure()) return e;
  run(j, nn, nthreads);
  done->typed_data()[0] = static_cast<int32_t>(nn);
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceDeformBuffer, DeformBuffer,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int32_t>("head")
                                  .Attr<int32_t>("nthreads"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceDeformHost, DeformHost,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::U32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Attr<int32_t>("head")
                                  .Attr<int32_t>("nthreads")
                                  .Attr<int64_t>("n_vertices"));
