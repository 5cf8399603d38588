// jaxface native weight solve: the iterations of jaxface.solve.admm.solve_weights in one call,
// on every core. XLA runs an iteration as a GEMM of (T, K) by (K, K) and a handful of
// elementwise passes over (T, K), each a loop over memory; here a frame's whole iteration
// (right-hand side with the temporal term, its inverse, relaxation, shrinkage and clip, dual
// step and residual) is one pass over its K numbers in registers. The data terms' inverses are
// built here too (Gauss-Jordan in double): XLA's inverse calls LAPACK, whose OpenBLAS threads
// then spin for about 0.1 s and take a core from the iterations and the dense frames after.
//
// Compiled into the library of jaxface/deform/native/deform.cc (jaxface.deform.native) as
// the XLA FFI target jaxface_admm. The operands are the data terms
// solve_weights builds in XLA, so both paths solve the same problem; only the order of the
// sums differs.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <thread>
#include <utility>
#include <vector>

#include "xla/ffi/api/ffi.h"
#include <immintrin.h>

namespace ffi = xla::ffi;

namespace jaxface_admm {

// a frame's numbers padded to 64 (8 vectors, one compiled variant: each more costs a second of
// compile at first use); more shapes go through XLA (jaxface.solve.admm.NATIVE_MAX_SHAPES)
constexpr int64_t MAX_SHAPES = 64;
constexpr int NV = MAX_SHAPES / 8;  // the vectors of a frame
constexpr int64_t Kp = MAX_SHAPES;

typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4)));

inline v8 loadu(const float* p) { return *reinterpret_cast<const v8u*>(p); }
inline v8 vmax(v8 a, v8 b) { return (v8)_mm256_max_ps((__m256)a, (__m256)b); }
inline v8 vmin(v8 a, v8 b) { return (v8)_mm256_min_ps((__m256)a, (__m256)b); }
inline v8 vabs(v8 a) { return (v8)_mm256_andnot_ps(_mm256_set1_ps(-0.0f), (__m256)a); }

// Threads wait for each other once per iteration (spinning, then yielding: an iteration is
// a fraction of a millisecond, a sleep would cost more than it).
class Barrier {
 public:
  explicit Barrier(int n) : n_(n) {}
  void wait() {
    const int gen = gen_.load(std::memory_order_acquire);
    if (count_.fetch_add(1, std::memory_order_acq_rel) + 1 == n_) {
      count_.store(0, std::memory_order_relaxed);
      gen_.fetch_add(1, std::memory_order_acq_rel);
      return;
    }
    for (int spin = 0; gen_.load(std::memory_order_acquire) == gen; ++spin)
      if (spin > 2000) std::this_thread::yield();
  }

 private:
  const int n_;
  std::atomic<int> count_{0};
  std::atomic<int> gen_{0};
};

struct Problem {
  int64_t T, K, n;  // frames, shapes (each frame's padded to Kp), valid frames (a prefix)
  const float* g2;         // (T, K) twice the data term's linear part
  const float *Af, *Ag;    // (K, K) the shared data term, (G, K, K) those of gap_rows
  const int32_t *grow, *lrow;  // gap_rows (G,), low_rows (L,)
  const float* Ut;         // (L, C, K) the low-rank frames' downdates
  int64_t G, L, C;
  // their inverses (built here): the shared (K, K), each gap row's (G, K, K), and each
  // low-rank frame's A^-1 U^T (L, C, K) and (I - U A^-1 U^T)^-1 (L, C, C)
  std::vector<float> Mf, Mg, Pt, Ci;
  std::vector<int32_t> kind;  // per frame: -1 shared, g >= 0 own inverse, -2 - l low rank
  std::vector<float> rho, thr, lo, hi;  // (Kp) each, zero padded
  float tau, s2, alpha, tol;  // tau, 2 smooth, over-relaxation, tolerance
  bool smooth_on;
  int64_t iterations;
  std::vector<float> G2, Z, U, XA, XB;  // (T, Kp) each
  int nth;
  Barrier* barrier;
  std::vector<float> slots;  // (2, nth) residuals of the last two iterations
  std::atomic<int64_t> done{0};
  float res = 0.0f;
};

// out = A^-1 (rows of ld floats) for a symmetric positive definite (n, n) A: Gauss-Jordan
// without pivoting, in double (w: scratch); NaN where a pivot is not positive (XLA's inverse
// gives no finite number there either, and the solve reports weights that are not finite)
void spd_inverse(const float* A, int64_t n, float* out, int64_t ld, std::vector<double>& w) {
  w.assign(A, A + n * n);
  double* a = w.data();
  for (int64_t q = 0; q < n; ++q) {
    double* rq = a + q * n;
    const double piv = rq[q];
    if (!(piv > 0.0)) {
      for (int64_t i = 0; i < n; ++i) std::fill(out + i * ld, out + i * ld + n, NAN);
      return;
    }
    const double ip = 1.0 / piv;
    rq[q] = 1.0;
    for (int64_t k = 0; k < n; ++k) rq[k] *= ip;
    for (int64_t i = 0; i < n; ++i) {
      if (i == q) continue;
      double* ri = a + i * n;
      const double f = ri[q];
      ri[q] = 0.0;
      for (int64_t k = 0; k < n; ++k) ri[k] -= f * rq[k];
    }
  }
  for (int64_t i = 0; i < n; ++i)
    for (int64_t k = 0; k < n; ++k) out[i * ld + k] = static_cast<float>(a[i * n + k]);
}

// this thread's share of the inverses: the gap rows' own, and the low-rank frames' factors
void setup(Problem& p, int tid) {
  const int64_t K = p.K, C = p.C;
  std::vector<double> w;
  for (int64_t g = p.G * tid / p.nth; g < p.G * (tid + 1) / p.nth; ++g)
    if (p.grow[g] >= 0 && p.grow[g] < p.n)
      spd_inverse(p.Ag + g * K * K, K, &p.Mg[g * K * Kp], Kp, w);
  std::vector<float> cap(C * C);
  for (int64_t l = p.L * tid / p.nth; l < p.L * (tid + 1) / p.nth; ++l) {
    if (p.lrow[l] < 0 || p.lrow[l] >= p.n) continue;
    const float* U = p.Ut + l * C * K;
    float* P = &p.Pt[l * C * K];
    for (int64_t c = 0; c < C; ++c) {  // P_c = U_c A^-1 (A^-1 symmetric)
      std::fill(P + c * K, P + (c + 1) * K, 0.0f);
      for (int64_t j = 0; j < K; ++j) {
        const float u = U[c * K + j];
        const float* row = &p.Mf[j * Kp];
        for (int64_t k = 0; k < K; ++k) P[c * K + k] += u * row[k];
      }
    }
    for (int64_t c = 0; c < C; ++c)
      for (int64_t d = 0; d < C; ++d) {
        float s = 0.0f;
        for (int64_t k = 0; k < K; ++k) s += U[c * K + k] * P[d * K + k];
        cap[c * C + d] = (c == d ? 1.0f : 0.0f) - s;
      }
    spd_inverse(cap.data(), C, &p.Ci[l * C * C], C, w);
  }
}

// x_f = rhs_f M for F frames at once (each row of M read once for all F), M (K, Kp) with
// zero padded rows; NV vectors, in registers
template <int F>
inline void gemv(const float* M, int64_t K, const float* const* rhs, float* const* x) {
  v8 acc[F][NV];
  for (int f = 0; f < F; ++f)
    for (int j = 0; j < NV; ++j) acc[f][j] = v8{};
  for (int64_t l = 0; l < K; ++l) {
    const float* row = M + l * Kp;
    for (int f = 0; f < F; ++f) {
      const v8 b = v8{} + rhs[f][l];
      for (int j = 0; j < NV; ++j) acc[f][j] += b * loadu(row + 8 * j);
    }
  }
  for (int f = 0; f < F; ++f)
    for (int j = 0; j < NV; ++j) *reinterpret_cast<v8u*>(x[f] + 8 * j) = acc[f][j];
}

// the right-hand side of frame t's x-step from the previous iterate X (its neighbours for
// the temporal term)
inline void rhs_of(const Problem& p, int64_t t, const float* X, const float* z, const float* u,
                   float* rhs, bool smooth) {
  const float* g = p.G2.data() + t * Kp;
  const v8 tau = v8{} + p.tau, s2 = v8{} + p.s2;
  const bool prev = t > 0, next = t + 1 < p.n;
  for (int64_t k = 0; k < Kp; k += 8) {
    v8 r = loadu(g + k) + loadu(p.rho.data() + k) * (loadu(z + k) - loadu(u + k));
    if (smooth) {
      const v8 xt = loadu(X + t * Kp + k);
      v8 lx = v8{};
      if (prev) lx += xt - loadu(X + (t - 1) * Kp + k);
      if (next) lx -= loadu(X + (t + 1) * Kp + k) - xt;
      r += tau * xt - s2 * lx;
    }
    *reinterpret_cast<v8u*>(rhs + k) = r;
  }
}

// (A - U U^T)^-1 rhs = y + P^T C^-1 (U y), y = A^-1 rhs in x: a low-rank frame's correction
inline void low_rank(const Problem& p, int32_t kd, float* x) {
  const int64_t l = -2 - kd, C = p.C, K = p.K;
  const float *Ut = p.Ut + l * C * K, *Pt = &p.Pt[l * C * K], *Ci = &p.Ci[l * C * C];
  float v[64], b[64];
  for (int64_t c = 0; c < C; ++c) {
    float s = 0.0f;
    for (int64_t k = 0; k < K; ++k) s += Ut[c * K + k] * x[k];
    v[c] = s;
  }
  for (int64_t c = 0; c < C; ++c) {
    float s = 0.0f;
    for (int64_t d = 0; d < C; ++d) s += Ci[c * C + d] * v[d];
    b[c] = s;
  }
  for (int64_t c = 0; c < C; ++c)
    for (int64_t k = 0; k < K; ++k) x[k] += b[c] * Pt[c * K + k];
}

// x-steps of frames [t, t + F) (F = 1 or 2) into x[f]
template <int F>
inline void xs(const Problem& p, int64_t t, const float* X, float* const* rhs, float* const* x,
               bool smooth) {
  for (int f = 0; f < F; ++f)
    rhs_of(p, t + f, X, &p.Z[(t + f) * Kp], &p.U[(t + f) * Kp], rhs[f], smooth);
  bool shared = true;
  for (int f = 0; f < F; ++f) shared = shared && p.kind[t + f] < 0;
  if (shared) {
    gemv<F>(p.Mf.data(), p.K, rhs, x);
  } else {
    for (int f = 0; f < F; ++f) {
      const int32_t kd = p.kind[t + f];
      gemv<1>(kd >= 0 ? &p.Mg[kd * p.K * Kp] : p.Mf.data(), p.K, rhs + f, x + f);
    }
  }
  for (int f = 0; f < F; ++f)
    if (p.kind[t + f] <= -2) low_rank(p, p.kind[t + f], x[f]);
}

// the warm start: each frame alone (z = u = 0, no temporal term), clipped to the bounds
void warm_start(Problem& p, int64_t t0, int64_t t1) {
  alignas(32) float rbuf[Kp], xbuf[Kp];
  float* rhs[1] = {rbuf};
  float* x[1] = {xbuf};
  for (int64_t t = t0; t < t1; ++t) {
    xs<1>(p, t, nullptr, rhs, x, false);
    for (int64_t k = 0; k < Kp; ++k)
      p.XA[t * Kp + k] = p.Z[t * Kp + k] = std::min(std::max(x[0][k], p.lo[k]), p.hi[k]);
  }
}

void worker(Problem& p, int tid, int64_t t0, int64_t t1) {
  alignas(32) float rbuf[2][Kp], xbuf[2][Kp];
  float* rhs[2] = {rbuf[0], rbuf[1]};
  float* x[2] = {xbuf[0], xbuf[1]};
  float* Xc = p.XA.data();
  float* Xn = p.XB.data();
  const v8 alpha = v8{} + p.alpha, beta = v8{} + (1.0f - p.alpha);
  const v8 sign = (v8)_mm256_set1_ps(-0.0f);
  setup(p, tid);
  p.barrier->wait();
  warm_start(p, t0, t1);
  p.barrier->wait();
  for (int64_t it = 0; it < p.iterations; ++it) {
    v8 rmax = v8{};
    for (int64_t t = t0; t < t1; t += 2) {
      const int F = t + 1 < t1 ? 2 : 1;
      if (F == 2)
        xs<2>(p, t, Xc, rhs, x, p.smooth_on);
      else
        xs<1>(p, t, Xc, rhs, x, p.smooth_on);
      for (int f = 0; f < F; ++f) {
        float *z = &p.Z[(t + f) * Kp], *u = &p.U[(t + f) * Kp], *xn = Xn + (t + f) * Kp;
        for (int64_t k = 0; k < Kp; k += 8) {
          const v8 xv = loadu(x[f] + k), zv = loadu(z + k), uv = loadu(u + k);
          const v8 xr = alpha * xv + beta * zv;
          const v8 v = xr + uv;
          const v8 shrunk = vmax(vabs(v) - loadu(p.thr.data() + k), v8{});
          const v8 sv = (v8)_mm256_or_ps((__m256)shrunk, _mm256_and_ps((__m256)v, (__m256)sign));
          const v8 zn = vmin(vmax(sv, loadu(p.lo.data() + k)), loadu(p.hi.data() + k));
          *reinterpret_cast<v8u*>(u + k) = uv + xr - zn;
          rmax = vmax(rmax, vmax(vabs(xr - zn), vabs(zn - zv)));
          *reinterpret_cast<v8u*>(z + k) = zn;
          *reinterpret_cast<v8u*>(xn + k) = xv;
        }
      }
    }
    float r = 0.0f;
    for (int i = 0; i < 8; ++i) r = std::max(r, rmax[i]);
    const int par = static_cast<int>(it & 1);
    p.slots[par * p.nth + tid] = r;
    p.barrier->wait();
    r = 0.0f;
    for (int i = 0; i < p.nth; ++i) r = std::max(r, p.slots[par * p.nth + i]);
    std::swap(Xc, Xn);
    if (r <= p.tol || it + 1 == p.iterations) {
      if (tid == 0) {
        p.res = r;
        p.done.store(it + 1);
      }
      return;
    }
  }
}

void solve(Problem& p, int nthreads) {
  std::vector<double> w;
  const int64_t K = p.K, C = p.C;
  p.Mf.assign(K * Kp, 0.0f);
  spd_inverse(p.Af, K, p.Mf.data(), Kp, w);
  p.Mg.assign(p.G * K * Kp, 0.0f), p.Pt.assign(p.L * C * K, 0.0f);
  p.Ci.assign(p.L * C * C, 0.0f);
  p.XA.assign(p.T * Kp, 0.0f);  // the previous iterate starts at the warm start
  const int nth = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(nthreads, p.n / 64)));
  p.nth = nth;
  Barrier barrier(nth);
  p.barrier = &barrier;
  p.slots.assign(2 * nth, 0.0f);
  std::vector<std::thread> pool;
  for (int i = 1; i < nth; ++i)
    pool.emplace_back(worker, std::ref(p), i, p.n * i / nth, p.n * (i + 1) / nth);
  worker(p, 0, 0, p.n / nth);
  for (auto& th : pool) th.join();
}

ffi::Error Admm(ffi::Buffer<ffi::F32> g2, ffi::Buffer<ffi::F32> Af, ffi::Buffer<ffi::F32> Ag,
                ffi::Buffer<ffi::F32> Ut, ffi::Buffer<ffi::S32> rows, ffi::Buffer<ffi::F32> vecs,
                ffi::Buffer<ffi::F32> scalars, ffi::Buffer<ffi::S32> counts,
                ffi::ResultBuffer<ffi::F32> zout, ffi::ResultBuffer<ffi::F32> rout,
                ffi::ResultBuffer<ffi::S32> nout, int32_t nthreads) {
  auto gd = g2.dimensions();
  auto ud = Ut.dimensions();
  if (gd.size() != 2 || ud.size() != 3 || counts.element_count() != 4 ||
      scalars.element_count() != 5)
    return ffi::Error::InvalidArgument("jaxface_admm: operand ranks do not agree");
  const int64_t T = gd[0], K = gd[1], C = ud[1];
  const int32_t* cn = counts.typed_data();
  const int64_t G = cn[3], L = static_cast<int64_t>(rows.element_count()) - G;
  if (K < 1 || K > MAX_SHAPES || Af.element_count() != static_cast<size_t>(K * K) || G < 0 ||
      Ag.element_count() != static_cast<size_t>(G * K * K) || ud[0] != L || ud[2] != K ||
      C < 1 || C > 64 || vecs.element_count() != static_cast<size_t>(4 * K))
    return ffi::Error::InvalidArgument("jaxface_admm: operand shapes do not agree");
  const int32_t *gap_rows = rows.typed_data(), *low_rows = gap_rows + G;
  const float* vk = vecs.typed_data();  // rho, thr (valid frames), lo, hi
  Problem p;
  p.T = T, p.K = K;
  const float* sc = scalars.typed_data();
  p.tau = sc[0], p.s2 = sc[1], p.alpha = sc[2], p.tol = sc[3];
  p.n = std::max<int64_t>(0, std::min<int64_t>(cn[0], T));
  p.iterations = std::max<int32_t>(cn[1], 1);
  p.smooth_on = cn[2] != 0 && sc[4] != 0.0f;
  p.g2 = g2.typed_data();
  p.Af = Af.typed_data(), p.Ag = Ag.typed_data(), p.Ut = Ut.typed_data();
  p.grow = gap_rows, p.lrow = low_rows;
  p.G = G, p.L = L, p.C = C;
  auto padded = [&](const float* a) {  // (Kp,) zero padded
    std::vector<float> v(Kp, 0.0f);
    return std::copy(a, a + K, v.begin()), v;
  };
  p.rho = padded(vk), p.thr = padded(vk + K), p.lo = padded(vk + 2 * K);
  p.hi = padded(vk + 3 * K);
  p.kind.assign(T, -1);
  for (int64_t i = 0; i < G; ++i) {
    const int32_t t = gap_rows[i];
    if (t >= 0 && t < T) p.kind[t] = static_cast<int32_t>(i);
  }
  for (int64_t i = 0; i < L; ++i) {
    const int32_t t = low_rows[i];
    if (t >= 0 && t < T) p.kind[t] = static_cast<int32_t>(-2 - i);
  }
  for (auto* v : {&p.G2, &p.Z, &p.U, &p.XB}) v->assign(T * Kp, 0.0f);
  for (int64_t t = 0; t < p.n; ++t) std::copy(p.g2 + t * K, p.g2 + (t + 1) * K, &p.G2[t * Kp]);
  if (p.n > 0) solve(p, nthreads);
  float* zo = zout->typed_data();
  for (int64_t t = 0; t < T; ++t) std::copy(&p.Z[t * Kp], &p.Z[t * Kp] + K, zo + t * K);
  rout->typed_data()[0] = p.n > 0 ? p.res : 0.0f;
  nout->typed_data()[0] = static_cast<int32_t>(p.n > 0 ? p.done.load() : 0);
  return ffi::Error::Success();
}

}  // namespace jaxface_admm

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxfaceAdmm, jaxface_admm::Admm,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()  // g2 (T, K)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // A_full (K, K)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // A_gap (G, K, K)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // Ut (L, C, K)
                                  .Arg<ffi::Buffer<ffi::S32>>()  // gap_rows (G), low_rows (L)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // rho, thr, lo, hi (4, K)
                                  .Arg<ffi::Buffer<ffi::F32>>()  // tau, 2 s, alpha, tol, s
                                  .Arg<ffi::Buffer<ffi::S32>>()  // n valid, iterations, on, G
                                  .Ret<ffi::Buffer<ffi::F32>>()  // z (T, K)
                                  .Ret<ffi::Buffer<ffi::F32>>()  // residual
                                  .Ret<ffi::Buffer<ffi::S32>>()  // iterations run
                                  .Attr<int32_t>("nthreads"));
