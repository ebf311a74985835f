"""Vector code for the fused stages on the CPU: inductor's scalar C++ compiled by clang, its
parallel loops marked `omp for simd`, run on torch's own OpenMP threads (the `split-clang` build
variant of mcrender.aot).

Why: inductor's own vector code for the stages spends its time on masks (bool tensors are
converted and stored lane by lane) and its scalar code passes g++ `-fno-tree-loop-vectorize`.
Left to the C compiler, the stages' loops still stay scalar: g++ finds no vector type for bool
loads; clang cannot prove the loop's pointers apart ("cannot identify array bounds"), cannot
vectorize the calls to `nextafterf` (the robust ray offsets call it ~11 times a row), and gives
up on loops that hold inductor's index bounds checks (each may throw: an exit from the loop). So
a `split-clang` build

- marks each parallel loop of a kernel `#pragma omp for simd`: its iterations are independent
  already (`omp for` shares them out between threads in any order), now also within a thread's
  lanes; reduction loops are left as they are; the loop's rows go out in chunks to whichever
  thread is free (`SCHEDULE`), so a thread the machine slows down does not hold the other up;
- writes nextafter as integer arithmetic on the float's bits (the same value as
  `std::nextafter` for every input: NaN, ±0, subnormals, ±inf; tested against torch.nextafter);
- checks the indirect indices of those loops after the loop (`defer_index_checks`): each lane
  ORs its failure into an `omp simd` reduction and reads index 0 instead of an index out of
  bounds; once the kernel's loops are done, a failure raises the error the check in the loop
  would have raised (with every bound checked named);
- runs the kernels on libgomp, torch's OpenMP runtime: clang's code calls LLVM's `__kmpc_*`
  entry points, which `KMP_GOMP` (a header the kernel includes) serves with libgomp's
  (GOMP_parallel, static and dynamic loop shares, barriers, a lock for reductions). So there is one thread
  pool, torch's, with torch's thread count, instead of libomp's beside it;
- compiles the kernels with clang (`MCRENDER_CLANG`, else `clang++` or the newest `clang++-N` on
  the PATH), found once per process (a test program with the header is compiled and linked).

Where a kernel needs an entry point KMP_GOMP lacks (a guided or runtime schedule, say), the package
does not load; the build then reports the variant as not built and keeps another.

The CPU's default variant where clang++ is found (mcrender.aot.variants; else split-scalar,
which is also what a failed or disagreeing split-clang build falls back to). Measured on the
2-core AVX2 CPU (README, Speed): the Cornell box's packages 0.40 s per 16-spp render against
0.77 s for split-scalar, its renders 0.83-1.05 s against 1.14-1.36 s. The Veach scene's
Beckmann stages (float64 erf, erfinv, log1p, atan2: MATH's double functions, always inlined) have
vectorized since 2026-12-24: on a 2-core AVX-512 EPYC its packages 0.33-0.38 s per 16-spp render
against 0.40-0.45 s while those loops were scalar.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from typing import Optional

# nextafter(a, b) of float and double as integer arithmetic on the bits, branch-free: the value
# of std::nextafter (NaN in: NaN out; a == b: b; from ±0 the smallest subnormal toward b; else
# one ulp toward b, which the bits' integer order gives on each side of zero); other types
# (half precision) keep std::nextafter
NEXTAFTER = (
    "[](auto a, auto b) {"
    " using T = decltype(a);"
    " if constexpr (sizeof(T) != 4 && sizeof(T) != 8) { return std::nextafter(a, b); } else {"
    " using I = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;"
    " I i; std::memcpy(&i, &a, sizeof(T));"
    " I j = (a == T(0)) ? ((b > a) ? I(1) : I(I(1) | (I(1) << (8 * sizeof(T) - 1))))"
    " : (((b > a) == (a > T(0))) ? I(i + 1) : I(i - 1));"
    " T r; std::memcpy(&r, &j, sizeof(T));"
    " return (a != a || b != b) ? T(a + b) : ((a == b) ? b : r); } }")

# The LLVM OpenMP entry points that clang's -fopenmp code calls, served by libgomp (torch's
# OpenMP runtime). Signatures as LLVM's kmp.h declares them. Semantics:
# - __kmpc_fork_call(loc, argc, microtask, args...): the microtask runs on a GOMP_parallel team
#   as microtask(&gtid, &btid, args...); it is called through a type of MAX_ARGS pointer
#   arguments, of which it reads its argc (the x86-64 and AArch64 calling conventions leave the
#   extra ones to the caller; other targets get no such call: #error below);
# - static loop shares (__kmpc_for_static_init_*): libomp's partition (schedule 33, chunked:
#   round robin of `chunk` iterations; every other static kind: one block a thread, balanced);
# - dynamic loop shares (__kmpc_dispatch_{init,next}_{4,8,4u,8u}, schedule 35 with any modifier;
#   any other schedule traps; the unsigned forms are collapsed loops, whose counts stay below
#   2^63): libgomp's dynamic work share (GOMP_loop_dynamic_start / _next, ended with
#   GOMP_loop_end_nowait once a thread finds none left; clang's own barrier follows the loop);
# - reductions (__kmpc_reduce*): always the "critical" method (return 1: the caller combines
#   under a lock, then calls the matching end);
# - gtid is the thread's number in the team (omp_get_thread_num), which the shim reads anew
#   wherever libomp would use it.
KMP_GOMP = r"""// mcrender: LLVM OpenMP entry points (__kmpc_*) served by libgomp (mcrender/clang_simd.py)
#pragma once
#if !defined(__x86_64__) && !defined(__aarch64__)
#error "mcrender's kmp-on-gomp calls: x86-64 and AArch64 only"
#endif
#include <cstdarg>
#include <cstddef>
#include <cstdint>
#include <type_traits>
#include <utility>
#include <omp.h>

extern "C" {
void GOMP_parallel(void (*)(void*), void*, unsigned, unsigned);
void GOMP_barrier(void);
void GOMP_critical_start(void);
void GOMP_critical_end(void);
bool GOMP_single_start(void);
bool GOMP_loop_dynamic_start(long, long, long, long, long*, long*);
bool GOMP_loop_dynamic_next(long*, long*);
void GOMP_loop_end_nowait(void);
}

namespace mcrender_kmp {
using i32 = int32_t;
constexpr int MAX_ARGS = 256;
struct Task { void* fn; i32 argc; void* argv[MAX_ARGS] = {}; };
inline thread_local unsigned next_threads = 0;  // __kmpc_push_num_threads's, for the next fork

template <size_t... I>
inline void call(void* f, i32* g, i32* b, void** a, std::index_sequence<I...>) {
  using F = void (*)(i32*, i32*, decltype((void)I, (void*)nullptr)...);
  reinterpret_cast<F>(f)(g, b, a[I]...);
}

inline void run(void* p) {
  Task* t = static_cast<Task*>(p);
  i32 g = omp_get_thread_num(), b = g;
  call(t->fn, &g, &b, t->argv, std::make_index_sequence<MAX_ARGS>{});
}

template <class T, class U>
inline void static_init(i32 sched, i32* last, T* lower, T* upper, U* stride, U incr, U chunk) {
  using W = std::make_unsigned_t<T>;
  if (incr > 0 ? *upper < *lower : *lower < *upper) { if (last) *last = 0; *stride = incr; return; }
  W trip = incr == 1 ? W(*upper - *lower) + 1 : incr == -1 ? W(*lower - *upper) + 1
         : incr > 0 ? W(*upper - *lower) / W(incr) + 1 : W(*lower - *upper) / W(-incr) + 1;
  W nth = W(omp_get_num_threads()), tid = W(omp_get_thread_num());
  if (sched == 33 && chunk > 0) {
    U span = chunk * incr;
    *stride = span * U(nth);
    *lower = T(*lower + span * U(tid));
    *upper = T(*lower + span - incr);
    if (last) *last = tid == ((trip - 1) / W(chunk)) % nth;
    return;
  }
  if (trip < nth) {
    if (tid < trip) *upper = *lower = T(*lower + U(tid) * incr);
    else *lower = T(*upper + incr);
    if (last) *last = tid == trip - 1;
  } else {
    W small = trip / nth, extras = trip % nth;
    *lower = T(*lower + incr * U(tid * small + (tid < extras ? tid : extras)));
    *upper = T(*lower + U(small) * incr - (tid < extras ? U(0) : incr));
    if (last) *last = tid == nth - 1;
  }
  *stride = U(trip) * incr;
}
// dynamic loop shares (`schedule(dynamic, chunk)`: __kmpc_dispatch_*): libgomp's dynamic work
// share, chunks of `chunk` iterations handed out on request; kmp's bounds are inclusive,
// GOMP's end exclusive. Only dynamic schedules come here (else: trap).
struct Dispatch { long lo, end, st, chunk; bool started; };
inline thread_local Dispatch dispatch = {0, 0, 1, 1, true};
template <class T, class S>
inline void dispatch_init(i32 sched, T lo, T up, S st, S chunk) {
  if ((sched & 0x3fffffff) != 35 || st == 0) __builtin_trap();  // (kmp_sch_dynamic_chunked, any modifier)
  dispatch = {long(lo), long(up) + long(st), long(st), chunk > 0 ? long(chunk) : 1, false};
}
template <class T, class S>
inline i32 dispatch_next(i32* last, T* lo, T* up, S* st) {
  long s = 0, e = 0;
  const bool got = dispatch.started ? GOMP_loop_dynamic_next(&s, &e)
      : (dispatch.started = true, GOMP_loop_dynamic_start(dispatch.lo, dispatch.end, dispatch.st, dispatch.chunk, &s, &e));
  if (!got) { GOMP_loop_end_nowait(); return 0; }
  *lo = T(s); *up = T(e - dispatch.st); *st = S(dispatch.st);
  if (last) *last = e == dispatch.end;
  return 1;
}
}  // namespace mcrender_kmp

#define MCRENDER_KMP extern "C" __attribute__((visibility("hidden")))
MCRENDER_KMP void __kmpc_fork_call(void*, int32_t argc, void* fn, ...) {
  if (argc < 0 || argc > mcrender_kmp::MAX_ARGS) __builtin_trap();
  mcrender_kmp::Task t;
  t.fn = fn;
  t.argc = argc;
  va_list ap;
  va_start(ap, fn);
  for (int32_t i = 0; i < argc; i++) t.argv[i] = va_arg(ap, void*);
  va_end(ap);
  unsigned n = mcrender_kmp::next_threads;
  mcrender_kmp::next_threads = 0;
  GOMP_parallel(&mcrender_kmp::run, &t, n, 0);
}
MCRENDER_KMP void __kmpc_push_num_threads(void*, int32_t, int32_t n) { mcrender_kmp::next_threads = n > 0 ? unsigned(n) : 0; }
MCRENDER_KMP int32_t __kmpc_global_thread_num(void*) { return omp_get_thread_num(); }
MCRENDER_KMP void __kmpc_for_static_init_4(void*, int32_t, int32_t s, int32_t* l, int32_t* lo, int32_t* up, int32_t* st, int32_t inc, int32_t ch) { mcrender_kmp::static_init(s, l, lo, up, st, inc, ch); }
MCRENDER_KMP void __kmpc_for_static_init_4u(void*, int32_t, int32_t s, int32_t* l, uint32_t* lo, uint32_t* up, int32_t* st, int32_t inc, int32_t ch) { mcrender_kmp::static_init(s, l, lo, up, st, inc, ch); }
MCRENDER_KMP void __kmpc_for_static_init_8(void*, int32_t, int32_t s, int32_t* l, int64_t* lo, int64_t* up, int64_t* st, int64_t inc, int64_t ch) { mcrender_kmp::static_init(s, l, lo, up, st, inc, ch); }
MCRENDER_KMP void __kmpc_for_static_init_8u(void*, int32_t, int32_t s, int32_t* l, uint64_t* lo, uint64_t* up, int64_t* st, int64_t inc, int64_t ch) { mcrender_kmp::static_init(s, l, lo, up, st, inc, ch); }
MCRENDER_KMP void __kmpc_for_static_fini(void*, int32_t) {}
MCRENDER_KMP void __kmpc_dispatch_init_4(void*, int32_t, int32_t s, int32_t lo, int32_t up, int32_t st, int32_t ch) { mcrender_kmp::dispatch_init(s, lo, up, st, ch); }
MCRENDER_KMP void __kmpc_dispatch_init_8(void*, int32_t, int32_t s, int64_t lo, int64_t up, int64_t st, int64_t ch) { mcrender_kmp::dispatch_init(s, lo, up, st, ch); }
MCRENDER_KMP int32_t __kmpc_dispatch_next_4(void*, int32_t, int32_t* l, int32_t* lo, int32_t* up, int32_t* st) { return mcrender_kmp::dispatch_next(l, lo, up, st); }
MCRENDER_KMP int32_t __kmpc_dispatch_next_8(void*, int32_t, int32_t* l, int64_t* lo, int64_t* up, int64_t* st) { return mcrender_kmp::dispatch_next(l, lo, up, st); }
MCRENDER_KMP void __kmpc_dispatch_init_4u(void*, int32_t, int32_t s, uint32_t lo, uint32_t up, int32_t st, int32_t ch) { mcrender_kmp::dispatch_init(s, lo, up, st, ch); }
MCRENDER_KMP void __kmpc_dispatch_init_8u(void*, int32_t, int32_t s, uint64_t lo, uint64_t up, int64_t st, int64_t ch) { mcrender_kmp::dispatch_init(s, lo, up, st, ch); }
MCRENDER_KMP int32_t __kmpc_dispatch_next_4u(void*, int32_t, int32_t* l, uint32_t* lo, uint32_t* up, int32_t* st) { return mcrender_kmp::dispatch_next(l, lo, up, st); }
MCRENDER_KMP int32_t __kmpc_dispatch_next_8u(void*, int32_t, int32_t* l, uint64_t* lo, uint64_t* up, int64_t* st) { return mcrender_kmp::dispatch_next(l, lo, up, st); }
MCRENDER_KMP void __kmpc_dispatch_deinit(void*, int32_t) {}
MCRENDER_KMP void __kmpc_barrier(void*, int32_t) { GOMP_barrier(); }
MCRENDER_KMP int32_t __kmpc_reduce_nowait(void*, int32_t, int32_t, size_t, void*, void (*)(void*, void*), void*) { GOMP_critical_start(); return 1; }
MCRENDER_KMP void __kmpc_end_reduce_nowait(void*, int32_t, void*) { GOMP_critical_end(); }
MCRENDER_KMP int32_t __kmpc_reduce(void*, int32_t, int32_t, size_t, void*, void (*)(void*, void*), void*) { GOMP_critical_start(); return 1; }
MCRENDER_KMP void __kmpc_end_reduce(void*, int32_t, void*) { GOMP_critical_end(); GOMP_barrier(); }
MCRENDER_KMP void __kmpc_critical(void*, int32_t, void*) { GOMP_critical_start(); }
MCRENDER_KMP void __kmpc_end_critical(void*, int32_t, void*) { GOMP_critical_end(); }
MCRENDER_KMP int32_t __kmpc_single(void*, int32_t) { return GOMP_single_start() ? 1 : 0; }
MCRENDER_KMP void __kmpc_end_single(void*, int32_t) {}
MCRENDER_KMP int32_t __kmpc_master(void*, int32_t) { return omp_get_thread_num() == 0; }
MCRENDER_KMP void __kmpc_end_master(void*, int32_t) {}
MCRENDER_KMP void __kmpc_serialized_parallel(void*, int32_t) {}
MCRENDER_KMP void __kmpc_end_serialized_parallel(void*, int32_t) {}
#undef MCRENDER_KMP
"""

# Float32 functions that vectorize (clang 19 has no vector library call for them): odd
# polynomials fitted here for the relative error (atan on [0, tan(pi/8)]: 7e-10; asin on
# [0, 1/2]: 5e-9, both below float32's 6e-8), the reductions of Cephes' atanf / asinf, the
# special values of std:: (NaN, ±0, ±inf, |x| > 1); float32 evaluation gives ~1-3 ulp. erf and
# log1p are evaluated in double and rounded once: erf as an odd polynomial on [0, 1] (relative
# error 1.3e-9) and 1 - exp(a fit of log erfc on [1, 4], absolute error 5e-9) beyond; log1p as
# log(u) x / (u - 1), u = 1 + x; erfinv as Winitzki's approximation refined by three Newton
# steps on that erf. All tested against torch on a dense grid. Double: atan2, atan, erf, erfinv,
# log1p, exp and log (the Beckmann sampler's float64 math), asin and acos within 1-4 ulps of
# double (below). Other types (and double sin, cos) keep std:: (and ATen's calc_erfinv). (A double
# sin and cos by Cody and Waite's reduction was 14x faster than std:: in a 512-bit loop, but only
# without the branch to std:: for large arguments, which its reduction cannot take; with the
# branch, clang's predicated loop lost most of it: not used.)
MATH = r"""
#include <cmath>
namespace mcrender_math {
inline float atan_unit(float a) {  // atan(a), a in [0, 1]
  const bool big = a > 0.41421356f;
  const float t = big ? (a - 1.0f) / (a + 1.0f) : a;
  const float z = t * t;
  const float p = ((((-0.060824543f * z + 0.10595766f) * z - 0.14243837f) * z + 0.1999849f) * z
                   - 0.33333316f) * z * t + t;
  return big ? p + 0.78539816f : p;
}
inline float asin_half(float s, float z) {  // asin(s), s in [0, 1/2], z = s * s
  return ((((0.042115133f * z + 0.02421363f) * z + 0.045462735f) * z + 0.07495361f) * z
          + 0.1666675f) * z * s + s;
}
inline float asin(float x) {
  const float a = std::fabs(x);
  const bool big = a > 0.5f;
  const float z = big ? 0.5f * (1.0f - a) : a * a;
  const float p = asin_half(big ? std::sqrt(z) : a, z);
  const float r = std::copysign(big ? 1.5707964f - 2.0f * p : p, x);
  return (a > 1.0f || x != x) ? NAN : r;
}
inline float acos(float x) {
  const float a = std::fabs(x);
  const bool big = a > 0.5f;
  const float z = big ? 0.5f * (1.0f - a) : a * a;
  const float p = asin_half(big ? std::sqrt(z) : a, z);
  const float r = big ? (x > 0.0f ? 2.0f * p : 3.1415927f - 2.0f * p) : 1.5707964f - std::copysign(p, x);
  return (a > 1.0f || x != x) ? NAN : r;
}
inline __attribute__((always_inline)) double erf_d(double x) {  // |x| <= 1 odd polynomial, else 1 - exp(log erfc fit)
  const double a = std::fabs(x), z = x * x, t = (std::fmin(a, 4.0) - 2.5) / 1.5;
  const double small = x * ((((((7.845642307202638e-05 * z - 0.0008007641166067198) * z
      + 0.0051880271272609635) * z - 0.026853645875226206) * z + 0.11283580864720075) * z
      - 0.37612625389378446) * z + 1.1283791656302853);
  const double q = ((((((((-2.0931987820826947e-06 * t + 4.139240964295965e-05) * t
      - 0.00022269310368905337) * t + 0.0008815193353890471) * t - 0.0031940061526749552) * t
      + 0.010961156274616357) * t - 0.03664651319554402) * t - 2.1237606970522283) * t
      - 8.02902109526533) * t - 7.806815276850875;
  const double large = std::copysign(a >= 4.0 ? 1.0 : 1.0 - std::exp(q), x);
  return a <= 1.0 ? small : large;
}
inline float erf(float x) { return x != x ? x : float(erf_d(x)); }
// (always inlined, its steps unrolled: an inner loop left in a loop keeps that loop scalar)
inline __attribute__((always_inline)) float erfinv(float yf) {  // in double: Winitzki's approximation, three Newton steps on erf_d
  const double y = yf, a = std::fabs(y);
  const double w = std::log((1.0 - a) * (1.0 + a)), b = 4.330746750799873 + 0.5 * w;
  double x = std::sqrt(std::sqrt(b * b - w / 0.147) - b);
#pragma clang loop unroll(full)
  for (int k = 0; k < 3; k++) x -= (erf_d(x) - a) / (1.1283791670955126 * std::exp(-x * x));
  const float r = float(std::copysign(x, y));
  return (a > 1.0 || yf != yf) ? NAN : (a == 1.0 ? std::copysign(INFINITY, yf) : r);
}
inline float log1p(float xf) {  // in double: log(u) x / (u - 1), u = 1 + x (Goldberg)
  const double x = xf, u = 1.0 + x;
  const double r = u == 1.0 ? x : std::log(u) * x / (u - 1.0);
  return xf == INFINITY ? xf : float(r);
}
// double: erf within 1 ulp (a Taylor series on [-1, 1]; beyond, 1 - erfc, erfc = exp(-x^2)
// erfcx(x) with erfcx a Chebyshev series on [1, 6]; 1 from 6 on), erfinv within 3 ulps (Winitzki's
// approximation, three Halley steps: on erf up to |y| = 1/2, on erfc beyond, where 1 - |y| is
// exact), log1p as log(u) x / (u - 1), atan from atan(k/4) + atan((a - k/4) / (1 + a k/4))
// (|t| <= 1/8: its Taylor series to t^19); coefficients computed with mpmath at 50 digits. Always
// inlined, their loops unrolled: a call or an inner loop left in a stage's loop keeps it scalar
// (the Veach scene's light stage calls erfinv eight times a row)
#define MCRENDER_MATH_INLINE inline __attribute__((always_inline))
// exp within 1 ulp: x = k ln2 + r with |r| <= ln2 / 2 (Cody and Waite's two-part ln2, from
// fdlibm), exp(r) its Taylor series to r^13 (the remainder below 0.05 ulp; 1 + r added last,
// with the rounding error of that sum carried), 2^k applied as two
// exact powers of two so that a subnormal result is rounded once; x clamped to [-746, 710],
// where the arithmetic itself gives 0 and inf. (std::exp in a 512-bit loop is a scalar call per
// lane: clang 19 maps only libmvec's 128- and 256-bit functions)
MCRENDER_MATH_INLINE double exp(double x) {
  const double xc = std::fmin(std::fmax(x, -746.0), 710.0);
  const double k = std::rint(xc * 1.4426950408889634);
  const double r = (xc - k * 6.93147180369123816490e-01) - k * 1.90821492927058770002e-10;
  static constexpr double c[12] = {
      1.6059043836821613e-10, 2.08767569878681e-09, 2.505210838544172e-08, 2.755731922398589e-07,
      2.7557319223985893e-06, 2.48015873015873e-05, 0.0001984126984126984, 0.001388888888888889,
      0.008333333333333333, 0.041666666666666664, 0.16666666666666666, 0.5};
  double q = c[0];
#pragma clang loop unroll(full)
  for (int j = 1; j < 12; ++j) q = q * r + c[j];
  // 1 + r + r^2 q: 1 + r split into its rounded sum and the exact error of that (|r| < 1)
  const double h = 1.0 + r, p = h + (((1.0 - h) + r) + r * r * q);
  const double k1 = std::floor(0.5 * k), k2 = k - k1;  // (each in [-538, 513]: normal powers)
  const double s1 = __builtin_bit_cast(double, (long long)(k1 + 1023.0) << 52);
  const double s2 = __builtin_bit_cast(double, (long long)(k2 + 1023.0) << 52);
  return x != x ? x : (p * s1) * s2;
}
// log within 1 ulp (also inside erfinv and log1p: std::log in a 512-bit loop is a scalar call per
// lane, 4x slower in a loop of its own): x = 2^e (1 + f) with 1 + f in [sqrt(1/2), sqrt(2)),
// log(1 + f) = 2 atanh(s), s = f / (2 + f), written f - f^2/2 + s (f^2/2 + R(s^2)) so that f
// enters exactly, R the series of 2 atanh(s) / s - 2 to s^26 (its remainder below 10^-20); e ln2
// from the two parts of ln2 of exp's reduction; subnormal x scaled by 2^54 first; 0, negative,
// inf and NaN as std::log.
MCRENDER_MATH_INLINE double log(double x) {
  const bool sub = x < 2.2250738585072014e-308;
  const double xs = sub ? x * 18014398509481984.0 : x;
  const long long b = __builtin_bit_cast(long long, xs);
  long long e = ((b >> 52) & 0x7ff) - 1023 - (sub ? 54 : 0);
  long long mb = (b & 0xfffffffffffffLL) | 0x3ff0000000000000LL;  // 1 + f in [1, 2)
  const bool half = mb > 0x3ff6a09e667f3bcdLL;                     // above sqrt(2): halve it
  mb -= half ? (1LL << 52) : 0;
  e += half ? 1 : 0;
  const double f = __builtin_bit_cast(double, mb) - 1.0, s = f / (2.0 + f), z = s * s, hf = 0.5 * f * f;
  const double R = z * (0.6666666666666666 + z * (0.4 + z * (0.2857142857142857 + z * (0.2222222222222222
      + z * (0.18181818181818182 + z * (0.15384615384615385 + z * (0.13333333333333333 + z * (0.11764705882352941
      + z * (0.10526315789473684 + z * (0.09523809523809523 + z * (0.08695652173913043 + z * (0.08
      + z * 0.07407407407407407))))))))))));
  const double dk = (double)e;
  const double r = dk * 6.93147180369123816490e-01 + (f - (hf - (s * (hf + R) + dk * 1.90821492927058770002e-10)));
  return x > 0.0 ? (x == INFINITY ? x : r) : (x == 0.0 ? -INFINITY : (x != x ? x : NAN));
}
MCRENDER_MATH_INLINE double erf_taylor(double x) {  // erf(x), |x| <= 1: x sum_n 2/sqrt(pi) (-x^2)^n / (n! (2n + 1)), n <= 18
  static constexpr double c[19] = {
      4.763348040515068e-18, -9.063970842808673e-17, 1.6342614095367152e-15, -2.7835162072109215e-14,
      4.4632242632864775e-13, -6.7113668551641105e-12, 9.422759064650411e-11, -1.2290555301717928e-09,
      1.4807192815879218e-08, -1.6365844691234924e-07, 1.6462114365889248e-06, -1.492565035840625e-05,
      0.00012055332981789664, -0.0008548327023450853, 0.005223977625442188, -0.026866170645131252,
      0.11283791670955126, -0.37612638903183754, 1.1283791670955126};
  const double z = x * x;
  double p = c[0];
#pragma clang loop unroll(full)
  for (int k = 1; k < 19; ++k) p = p * z + c[k];
  return x * p;
}
MCRENDER_MATH_INLINE double erfcx_16(double x) {  // erfc(x) exp(x^2), x in [1, 6]: Chebyshev series in 0.4 x - 1.4 (Clenshaw)
  static constexpr double c[29] = {
      0.20196598791223083, -0.147884835533987, 0.05188222158351389, -0.017525709964867527,
      0.005721802417478219, -0.0018109803028142997, 0.0005570714353927344, -0.00016689473052528832,
      4.878565911493746e-05, -1.3935932859822488e-05, 3.895514595190115e-06, -1.0668392337070025e-06,
      2.865502572057316e-07, -7.555861081756622e-08, 1.957586342968354e-08, -4.987110132992565e-09,
      1.2501871239431183e-09, -3.0858852312872416e-10, 7.504484747602075e-11, -1.7990193064432053e-11,
      4.25347830122088e-12, -9.92315607537652e-13, 2.285294689027943e-13, -5.197545128838963e-14,
      1.1678402647273797e-14, -2.593300539647079e-15, 5.693144752523706e-16, -1.2360008955300707e-16,
      2.65449529106721e-17};
  const double t = 0.4 * x - 1.4, t2 = t + t;
  double b1 = 0.0, b2 = 0.0;
#pragma clang loop unroll(full)
  for (int k = 28; k >= 1; --k) { const double b0 = t2 * b1 - b2 + c[k]; b2 = b1; b1 = b0; }
  return t * b1 - b2 + c[0];
}
MCRENDER_MATH_INLINE double erfc_pos(double a) {  // erfc(a), a >= 0
  const double c = std::fmin(std::fmax(a, 1.0), 6.0);
  return a < 1.0 ? 1.0 - erf_taylor(std::fmin(a, 1.0)) : (a >= 6.0 ? 0.0 : exp(-c * c) * erfcx_16(c));
}
MCRENDER_MATH_INLINE double erf(double x) {
  const double a = std::fabs(x);
  const double r = a <= 1.0 ? erf_taylor(x) : std::copysign(1.0 - erfc_pos(a), x);
  return x != x ? x : r;
}
MCRENDER_MATH_INLINE double erfinv(double y) {
  const double a = std::fabs(y), q = 1.0 - a;
  const double w = log(q * (1.0 + a)), b = 4.330746750799873 + 0.5 * w;
  double x = std::sqrt(std::sqrt(b * b - w / 0.147) - b);
#pragma clang loop unroll(full)
  for (int k = 0; k < 3; k++) {  // Halley: f = erf(x) - |y|, f' = 2/sqrt(pi) e^-x^2, f'' = -2 x f'
    const double e = exp(-x * x), lo = erf_taylor(std::fmin(x, 1.0));
    const double ec = x < 1.0 ? 1.0 - lo : (x >= 6.0 ? 0.0 : e * erfcx_16(std::fmin(x, 6.0)));  // erfc(x)
    const double d = (a <= 0.5 ? lo - a : q - ec) / (1.1283791670955126 * e);
    x -= d / (1.0 + x * d);
  }
  return (a > 1.0 || y != y) ? NAN : (a == 1.0 ? std::copysign(INFINITY, y) : std::copysign(x, y));
}
MCRENDER_MATH_INLINE double log1p(double x) {
  const double u = 1.0 + x;
  const double r = u == 1.0 ? x : log(u) * (x / (u - 1.0));
  return x == INFINITY ? x : r;
}
// sin and cos of float within 1 ulp (all but a few results correctly rounded), computed in double:
// |x| = k pi/2 + r, |r| <= pi/4, by Cody and Waite's reduction with pi/2 in three doubles and fused
// multiply-adds (exact for k < 2^31); from |x| >= 2^30 on, x = M 2^e (M the 24-bit significand) is
// first taken mod 2 pi as M (2^e mod 2 pi), so that every float is reduced to a few units of
// 10^-16. 2^e mod 2 pi is 2 pi frac(2^e / 2 pi): 1/(2 pi) in four doubles (212 bits), each times
// 2^e exactly, less its nearest integer exactly, the four rests summed in double-double. (Not a
// table of 2^e mod 2 pi: a table's load carries no mark of the loop's parallel accesses, and
// then clang vectorized no loop that also gathered, the Veach scene's light stage among them.)
// sin r and cos r their Taylor series to r^11 and r^12 (remainders below 10^-11, a thousandth of
// a float's ulp). Why: libmvec's vector sinf and cosf (up to 4 ulp) and libm's scalar ones
// differ, so a stage's values depended on which rows its threads' vector loops ended on (their
// scalar remainders): a render's bits changed with the thread count. This code is the same in
// the vector lanes and the remainder.
static constexpr double INV_2PI_0 = 0x1.45f306dc9c883p-3, INV_2PI_1 = -0x1.6b01ec5417056p-57,
    INV_2PI_2 = -0x1.6447e493ad4cep-111, INV_2PI_3 = 0x1.e21c820ff28b2p-165;  // sum: 1/(2 pi)
MCRENDER_MATH_INLINE double centred_frac(double t) { return t - std::rint(t); }  // exact, in [-1/2, 1/2]
MCRENDER_MATH_INLINE void two_sum(double a, double b, double& s, double& e) {  // s + e = a + b exactly
  s = a + b;
  const double bb = s - a;
  e = (a - (s - bb)) + (b - bb);
}
// 2^e mod 2 pi as th + tl, in [-pi, pi] (up to ~1e-31), e in [7, 104]
MCRENDER_MATH_INLINE void two_e_mod_2pi(int e, double& th, double& tl) {
  const double p2 = __builtin_bit_cast(double, (unsigned long long)(e + 1023) << 52);  // 2^e
  double s, err, s2, e2;
  two_sum(centred_frac(INV_2PI_0 * p2), centred_frac(INV_2PI_1 * p2), s, err);
  two_sum(centred_frac(s), centred_frac(INV_2PI_2 * p2), s2, e2);
  err += e2;
  two_sum(centred_frac(s2), centred_frac(INV_2PI_3 * p2), s, e2);
  err += e2;
  const double fh = centred_frac(s);  // frac(2^e / 2 pi) = fh + err, up to an integer
  th = 6.283185307179586 * fh;
  tl = std::fma(6.283185307179586, fh, -th) + (6.283185307179586 * err + 2.4492935982947064e-16 * fh);
}
// (sin, cos) of float x as doubles, before the rounding to float
MCRENDER_MATH_INLINE void sincos_f(float xf, double& s_out, double& c_out) {
  const float af = std::fabs(xf);
  const unsigned int bits = __builtin_bit_cast(unsigned int, af);
  const bool huge = af >= 1073741824.0f;  // 2^30
  const int e = (int)(bits >> 23) - 150;  // af = M 2^e
  const double M = (double)((bits & 0x7fffffu) | 0x800000u);
  double th, tl;
  two_e_mod_2pi(e < 7 ? 7 : (e > 104 ? 104 : e), th, tl);
  const double ph = M * th, pl = std::fma(M, th, -ph) + M * tl;  // M (2^e mod 2 pi), |.| < 2^24 pi
  const double y = huge ? ph : (double)af, yl = huge ? pl : 0.0;
  const double k = std::rint(y * 0.6366197723675814);
  double r = std::fma(-k, 1.5707963267948966, y);
  r = std::fma(-k, 6.123233995736766e-17, r);
  r = std::fma(-k, -1.4973849048591698e-33, r) + yl;
  const double z = r * r;
  const double S = r + r * z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040 + z * (1.0 / 362880
      + z * (-1.0 / 39916800)))));
  const double C = 1.0 + z * (-0.5 + z * (1.0 / 24 + z * (-1.0 / 720 + z * (1.0 / 40320 + z * (-1.0 / 3628800
      + z * (1.0 / 479001600))))));
  const long long q = (long long)(k == k ? k : 0.0) & 3;  // (NaN: no cast of NaN to an integer)
  const double s = (q & 1) ? C : S, c = (q & 1) ? S : C;
  s_out = (q & 2) ? -s : s;
  c_out = ((q + 1) & 2) ? -c : c;
}
MCRENDER_MATH_INLINE float sin(float x) {
  double s, c;
  sincos_f(x, s, c);
  const float r = (float)(std::signbit(x) ? -s : s);
  return x != x ? x : (std::fabs(x) == INFINITY ? NAN : r);  // (sin(-0) = -0 by the sign)
}
MCRENDER_MATH_INLINE float cos(float x) {
  double s, c;
  sincos_f(x, s, c);
  return x != x ? x : (std::fabs(x) == INFINITY ? NAN : (float)c);
}
MCRENDER_MATH_INLINE double atan_unit(double a) {  // atan(a), a in [0, 1]
  const double k = std::floor(4.0 * a + 0.5), c = 0.25 * k;
  const double t = (a - c) / (1.0 + a * c), z = t * t;
  const double p = t + t * z * (-1.0 / 3 + z * (1.0 / 5 + z * (-1.0 / 7 + z * (1.0 / 9 + z * (-1.0 / 11
      + z * (1.0 / 13 + z * (-1.0 / 15 + z * (1.0 / 17 + z * (-1.0 / 19)))))))));
  const double base = k < 0.5 ? 0.0 : k < 1.5 ? 0.24497866312686414 : k < 2.5 ? 0.4636476090008061
      : k < 3.5 ? 0.6435011087932844 : 0.7853981633974483;
  return base + p;
}
// atan2 and atan of float and double from their atan_unit (Cephes' reductions; the special values
// of std::: NaN, ±0, ±inf, the sign of y, ±pi for x = -0)
template <class T> MCRENDER_MATH_INLINE T atan2_of(T y, T x) {
  const T ax = std::fabs(x), ay = std::fabs(y);
  const T mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
  const bool infs = (ax == T(INFINITY)) & (ay == T(INFINITY));
  T r = atan_unit(infs ? T(1) : (mx == T(0) ? T(0) : mn / mx));
  r = ay > ax ? T(1.5707963267948966) - r : r;
  r = std::signbit(x) ? T(3.141592653589793) - r : r;
  r = std::copysign(r, y);
  return (x != x || y != y) ? x + y : r;
}
template <class T> MCRENDER_MATH_INLINE T atan_of(T x) {
  const T a = std::fabs(x);
  const T r = a > T(1) ? T(1.5707963267948966) - atan_unit(T(1) / a) : atan_unit(a);
  return x != x ? x : std::copysign(r, x);
}
MCRENDER_MATH_INLINE float atan2(float y, float x) { return atan2_of(y, x); }
MCRENDER_MATH_INLINE double atan2(double y, double x) { return atan2_of(y, x); }
MCRENDER_MATH_INLINE float atan(float x) { return atan_of(x); }
MCRENDER_MATH_INLINE double atan(double x) { return atan_of(x); }
// double asin and acos within 3 ulps, from atan2 and c = sqrt(1 - x^2) (1 - x^2 rounded once, by
// a fused multiply-add): std::'s have no vector function that clang maps, and a scalar call keeps
// a loop scalar (the float64 spherical triangle sampling's asin). |x| > 1: c is NaN, so the result.
MCRENDER_MATH_INLINE double acos_c(double x) { return std::sqrt(std::fma(-x, x, 1.0)); }
MCRENDER_MATH_INLINE double asin(double x) { return atan2_of(x, acos_c(x)); }
MCRENDER_MATH_INLINE double acos(double x) { return atan2_of(acos_c(x), x); }
template <class A, class B> inline auto atan2(A y, B x) { return std::atan2(y, x); }
template <class A> inline auto atan(A x) { return std::atan(x); }
template <class A> inline auto asin(A x) { return std::asin(x); }
template <class A> inline auto acos(A x) { return std::acos(x); }
template <class A> inline auto erf(A x) { return std::erf(x); }
template <class A> inline auto erfinv(A x) { return calc_erfinv(x); }
template <class A> inline auto log1p(A x) { return std::log1p(x); }
template <class A> inline auto exp(A x) { return std::exp(x); }
template <class A> inline auto log(A x) { return std::log(x); }
template <class A> inline auto sin(A x) { return std::sin(x); }
template <class A> inline auto cos(A x) { return std::cos(x); }
}  // namespace mcrender_math
"""
# the inductor ops that call MATH's functions
MATH_OPS = ("atan2", "atan", "asin", "acos", "erf", "erfinv", "log1p", "exp", "log", "sin", "cos")

# compile and link flags of the kernels: OpenMP code generation in clang's front end only
# (-Xclang -fopenmp: the driver then links no libomp), libgomp linked as g++'s kernels link it;
# math functions that do not set errno (nothing reads it), so that sqrt, tan, exp, log and pow
# vectorize, the last four as glibc's vector functions (libmvec: up to 4 ulp; MATH's own serve the
# float32 sin and cos, whose libmvec and libm values differ, and the float64 exp and log). (clang 19
# maps libmvec's 128- and 256-bit functions only: in a 512-bit loop of an AVX-512 CPU it calls the
# scalar function lane by lane. -mprefer-vector-width=256 avoids that, but made the Veach scene's
# hit stage 10-25% slower on an AVX-512 EPYC, its light stage no faster: not passed.) Vector
# loops are not interleaved (-force-vector-interleave=1): the variant's stages fuse into loops of
# ~1000 lines a row (aot.FUSION_SIZE), which clang's default of four vectors a trip made no
# faster than the unfused loops (likely spilled registers; measured: README, Speed).
OPENMP_PASSTHROUGH = ["-Xclang", "-fopenmp", "-fno-math-errno", "-fveclib=libmvec",
                      "-mllvm", "-force-vector-interleave=1"]
OPENMP_LIBS = ["gomp", "mvec"]
# the parallel loops' schedule: chunks of 2048 rows handed to whichever thread is free (KMP_GOMP's
# dispatch, on libgomp's dynamic work share), not one fixed half per thread. On a machine whose
# cores are not all the process's all the time (a VM whose host takes a core away for a while:
# 3-33% steal time on the 2-core CI machine), a fixed share makes the other thread wait at the
# loop's end; the idle one spun in libgomp for ~15% of each thread's samples (perf, Cornell).
# Alternated in one process, eight renders each (README, Speed): Veach 13.32 s against 14.35 s,
# the Cornell box 22.0 against 29.7 s and 24.45 against 24.83 s; CPU time 3-10% less; the
# same images bit for bit (each row's values do not depend on which thread computes them).
SCHEDULE = " schedule(dynamic, 2048)"

_found: dict = {}  # "cxx": the clang++ found (or None), "why": why none


def header() -> str:
    """The path of the kernels' header (KMP_GOMP and MATH) on disk: written once into a
    directory of this user's only (0700, else a fresh one), named by its content's hash."""
    text = KMP_GOMP + MATH
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    d = _state.get("dir")
    if d is None:
        d = os.path.join(tempfile.gettempdir(), f"mcrender-clang-{os.getuid()}")
        os.makedirs(d, mode=0o700, exist_ok=True)
        st = os.stat(d)
        if st.st_uid != os.getuid() or st.st_mode & 0o077:
            d = tempfile.mkdtemp(prefix="mcrender-clang-")
        _state["dir"] = d
    path = os.path.join(d, f"kernels-{digest}.h")
    if not os.path.exists(path):
        fd, tmp = tempfile.mkstemp(suffix=".h", dir=d)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path


_state: dict = {}  # "dir": where header() writes


def compiler() -> Optional[str]:
    """The clang++ that builds `split-clang` packages, or None (see `why_not`). Looked up once per
    process: MCRENDER_CLANG, else clang++, else the newest clang++-N on the PATH, kept if it
    compiles and links an OpenMP program on libgomp through KMP_GOMP that gives the right sum.
    A compiler that passed is remembered on disk (`_probe_record`), since the probe takes ~0.3 s
    of every process and the variant it decides is part of every package's key."""
    if "cxx" not in _found:
        _found["cxx"], _found["why"] = _find()
    return _found["cxx"]


def why_not() -> str:
    """Why `compiler()` is None ('' when there is one)."""
    compiler()
    return _found["why"]


_PROBE = """#include "{header}"
#include <cstdio>
int main() {{
  long n = 0, s = 0;
  #pragma omp parallel reduction(+:n)
  n += 1;
  #pragma omp parallel
  {{
    #pragma omp for simd reduction(+:s)
    for (long i = 0; i < 1000; i++) s += i;
  }}
  std::printf("%ld %ld\\n", n > 0 ? 1L : 0L, s);
}}
"""


def _find() -> tuple:
    named = os.environ.get("MCRENDER_CLANG", "").strip()
    if named:
        names = [named]
    else:
        names = ["clang++"] + [f"clang++-{v}" for v in range(30, 13, -1)]
    cands = [p for p in (shutil.which(n) for n in names) if p]
    if not cands:
        return None, (f"MCRENDER_CLANG={named!r} is not on the PATH" if named
                      else "no clang++ on the PATH")
    cxx = cands[0]
    record = _probe_record(cxx)
    try:
        if record is not None and record.exists():
            return cxx, ""
    except OSError:  # (a directory that cannot be read: probe, as without a record)
        record = None
    with tempfile.TemporaryDirectory(prefix="mcrender-clang") as d:
        f, exe = os.path.join(d, "t.cpp"), os.path.join(d, "t")
        with open(f, "w") as fh:
            fh.write(_PROBE.format(header=header()))
        try:
            r = subprocess.run([cxx, "-std=c++17", "-O2", *OPENMP_PASSTHROUGH, f, "-o", exe,
                                *(f"-l{lib}" for lib in OPENMP_LIBS)], capture_output=True, text=True, timeout=120)
            if r.returncode != 0:
                first = (r.stderr.strip().splitlines() or [""])[0][:200]
                return None, (f"{cxx} does not build an OpenMP program on libgomp (omp.h missing? "
                              f"libomp's development files give clang one): {first}")
            out = subprocess.run([exe], capture_output=True, text=True, timeout=60).stdout.split()
        except (OSError, subprocess.SubprocessError) as exc:
            return None, f"{cxx} did not run: {exc}"
        if out != ["1", "499500"]:
            return None, f"{cxx}'s OpenMP program on libgomp computed {out}, not ['1', '499500']"
    if record is not None:
        with contextlib.suppress(OSError):
            record.parent.mkdir(parents=True, exist_ok=True)
            record.write_text(cxx + "\n")
    return cxx, ""


def _probe_record(cxx: str):
    """The file that says `cxx` passed the probe (a Path, None where the compiler cannot be
    read): named by the compiler binary (its real path, size and modification time), the probe
    with its header and flags, and the libgomp torch loaded; a compiler replaced or upgraded, or
    a changed probe, is probed again. Only a pass is remembered: a failing compiler is probed
    in each process (a fix, such as installing libomp's headers, leaves the binary as it is)."""
    from pathlib import Path

    from .aot import cache_dir
    try:
        real = os.path.realpath(cxx)
        st = os.stat(real)
    except OSError:
        return None
    h = hashlib.blake2b(digest_size=10)
    for part in (real, st.st_size, st.st_mtime_ns, _PROBE, KMP_GOMP, MATH, OPENMP_PASSTHROUGH, OPENMP_LIBS,
                 _gomp_path()):
        h.update(repr(part).encode() + b"\0")
    return Path(cache_dir()) / "native" / f"clang-probe-{h.hexdigest()}.ok"


def _gomp_path() -> str:
    """The libgomp this process has loaded (torch's), '' where none is found."""
    with contextlib.suppress(OSError):
        with open("/proc/self/maps") as f:
            for line in f:
                if "libgomp" in line:
                    return line.split()[-1]
    return ""


# an index bounds check of inductor's C++ (CppKernel.indirect_assert without vectors; the
# printed bound names the checked variable)
_CHECK = re.compile(r'^(?P<ind>\s*)AOTI_TORCH_CHECK\((?P<cond>.*), "index out of bounds: '
                    r'(?P<print>(?:[^"]*?<= )?(?P<var>tmp\d+)(?: < [^"]*)?)"\);\s*$')
FLAG = "mcrender_index_error"  # the kernel's OR of its deferred checks' failures


_ALIAS = re.compile(r"^\s*auto (tmp\d+) = (?:c10::convert<[\w:]+>\((tmp\d+)\)|(tmp\d+));\s*$")
_DEF = re.compile(r"^\s*auto (tmp\d+) = ")
_LOAD_INDEX = re.compile(r"\[static_cast<int64_t>\(([^\]]*)\)\]")
_TMP = re.compile(r"\btmp\d+\b")
_POSITIVE_UPPER = re.compile(r"< [1-9]\d*L?$")  # a check's printed upper bound, a literal >= 1


def _defer_in_loop(body: list) -> Optional[tuple]:
    """`_defer_in_block` of each top-level block of a loop's body (inductor writes the nests of
    an outer-loop fusion as blocks, each with its own temporaries' names from tmp0); None where
    one of them has checks it cannot defer (then the loop keeps all its checks)."""
    lines = [b for b in body if b.strip()]
    base = min((len(b) - len(b.lstrip()) for b in lines), default=0)
    blocks, cur = [], []
    for b in body:
        cur.append(b)
        if b.strip() == "}" and len(b) - len(b.lstrip()) == base:
            blocks.append(cur)
            cur = []
    if cur:
        blocks.append(cur)
    out, checked, any_check = [], [], False
    for blk in blocks:
        if not any(_CHECK.match(b) for b in blk):
            out += blk
            continue
        any_check = True
        got = _defer_in_block(blk)
        if got is None:
            return None
        out += got[0]
        checked += got[1]
    return (out, checked) if any_check else None


def _defer_in_block(body: list) -> Optional[tuple]:
    """One nest of an `omp for simd` loop with its index checks deferred, and the bounds
    checked; None where it has none or one that cannot be deferred (`defer_index_checks`).
    A check's clamp covers the checked value and its aliases: inductor checks
    `auto tmp55 = c10::convert<int64_t>(tmp54)` and may load with tmp53, tmp54 = tmp53."""
    checks = {k: m for k, m in enumerate(_CHECK.match(b) for b in body) if m}
    if not checks:
        return None
    if any(not _POSITIVE_UPPER.search(m["print"]) for m in checks.values()):
        return None  # (index 0 is in bounds only below a bound of at least 1 known at build time)
    defined = [d[1] for d in map(_DEF.match, body) if d]
    if len(defined) != len(set(defined)):
        return None  # (a name defined twice, in nested scopes: the groups below would mix them)
    parent: dict = {}  # the aliases' groups (union-find over `auto a = b;` and conversions)

    def root(v):
        while parent.get(v, v) != v:
            v = parent[v]
        return v

    where: dict = {}  # variable -> the line that defines it
    for k, b in enumerate(body):
        d = _DEF.match(b)
        if d:
            where[d[1]] = k
        m = _ALIAS.match(b)
        if m:
            parent[root(m[1])] = root(m[2] or m[3])
    groups: dict = {}
    for v in where:
        groups.setdefault(root(v), []).append(v)
    out, checked = [], []
    for k, b in enumerate(body):
        m = checks.get(k)
        if m is None:
            out.append(b)
            continue
        group = groups.get(root(m["var"]), [m["var"]])
        uses = [j for j, line in enumerate(body)
                if any(t in group for idx in _LOAD_INDEX.findall(line) for t in _TMP.findall(idx))]
        first = min((where[v] for v in group if v in where), default=None)
        rhs = body[first].split("=", 1)[1] if first is not None else ""
        direct = not (_TMP.search(rhs) or "[" in rhs)  # (no temporary, no load: loop variables)
        if (uses and min(uses) < k) or (not uses and direct):
            # (a load or store before its check would use the index unchecked; a checked index
            # computed from the loop's own variables alone, e.g. `x0 + ks2`, may be loaded by
            # that expression, which names none of the group and would not see the clamp. A
            # data-dependent index that no load names is not read: inductor folded its load,
            # e.g. into a constant of a one-entry table.)
            return None
        clamp = " ".join(f"{v} = mcrender_in ? {v} : decltype({v})(0);"
                         for v in sorted(group, key=where.get) if where.get(v, k) < k)
        out.append(f"{m['ind']}{{ const bool mcrender_in = {m['cond']}; {FLAG} |= !mcrender_in; {clamp} }}")
        checked.append(m["print"])
    return out, checked


def defer_index_checks(src: str) -> str:
    """Move the index bounds checks out of a kernel's `omp for simd` loops (inductor C++ of one
    kernel function, `KernelGroup.codegen_group`'s text): in each such loop, a check becomes an
    OR of its failure into FLAG (the loop's `reduction(|:FLAG)`), and the index a failed lane
    reads becomes 0, in the checked value and in each of its aliases defined before the check
    (in bounds; that lane's value is never used: the kernel raises); after the
    kernel's loops, one AOTI_TORCH_CHECK raises the error, naming the bounds checked. Checks
    outside such loops, and kernels not in inductor's known layout, are left as they are; so are
    all the checks of a loop where one of them has no literal upper bound >= 1, where a name is
    defined twice in one nest, where a checked index is used before its check, or where one is
    computed from the loop's variables alone and named by no load or store.
    (A failed lane's stores go to index 0 before the kernel raises.)"""
    lines = src.split("\n")
    top = [i for i, ln in enumerate(lines) if ln.strip() == "std::atomic<int> inductor_cpu_integer_div_error{0};"]
    end = [i for i, ln in enumerate(lines) if ln.strip() == "inductor_cpu_integer_div_error_flag = nullptr;"]
    if len(top) != 1 or len(end) != 1 or end[0] < top[0]:
        return src
    out: list = []
    checked: list = []
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.strip().startswith("#pragma omp for simd") and i + 2 < len(lines) \
                and lines[i + 1].strip().startswith("for(") and lines[i + 2].strip() == "{":
            ind = lines[i + 2][:len(lines[i + 2]) - len(lines[i + 2].lstrip())]
            close = ind + "}"  # (the line that closes the loop)
            body = []
            j = i + 3
            while j < len(lines) and lines[j] != close:
                body.append(lines[j])
                j += 1
            if j == len(lines):  # (no closing brace at the loop's depth: not the known layout)
                return src
            deferred = _defer_in_loop(body)
            if deferred is not None:
                out += [ln.rstrip() + f" reduction(|:{FLAG})", lines[i + 1], lines[i + 2]] + deferred[0]
                checked += deferred[1]
            else:
                out += lines[i:i + 3] + body
            out.append(close)
            i = j + 1
            continue
        out.append(ln)
        i += 1
    if not checked:
        return src
    names = ", ".join(dict.fromkeys(checked))
    if len(names) > 300:
        names = names[:300] + " ..."
    k_top = next(k for k, ln in enumerate(out) if ln.strip() == "std::atomic<int> inductor_cpu_integer_div_error{0};")
    ind = out[k_top][:len(out[k_top]) - len(out[k_top].lstrip())]
    out.insert(k_top + 1, f"{ind}int {FLAG} = 0;")
    k_end = next(k for k, ln in enumerate(out) if ln.strip() == "inductor_cpu_integer_div_error_flag = nullptr;")
    out.insert(k_end + 1, f'{ind}AOTI_TORCH_CHECK(!{FLAG}, "index out of bounds (checked after the loops): {names}");')
    return "\n".join(out)


PREFIX = "#include <torch/csrc/inductor/cpp_prefix.h>"


def kernel_source(src: str) -> str:
    """A kernel function's text for clang: KMP_GOMP included after inductor's prefix, and the
    index checks of its `omp for simd` loops deferred (`defer_index_checks`)."""
    src = defer_index_checks(src)
    if PREFIX in src:
        src = src.replace(PREFIX, f'{PREFIX}\n#include "{header()}"', 1)
    return src


@contextlib.contextmanager
def codegen():
    """While in it, inductor's C++ code generation marks parallel loops `omp for simd`, writes
    nextafter as bit arithmetic, defers the index checks of those loops and includes KMP_GOMP,
    and its builds compile OpenMP for libgomp (module docstring). Raises RuntimeError where this
    torch's inductor lacks the hooks (LoopLevel.lines, CppOverrides.nextafter,
    KernelGroup.codegen_group, cpp_builder._get_openmp_args)."""
    try:
        from torch._inductor import cpp_builder
        from torch._inductor.codegen import cpp as icpp
        lines, nextafter = icpp.LoopLevel.lines, icpp.CppOverrides.__dict__["nextafter"]
        group, openmp = icpp.KernelGroup.codegen_group, cpp_builder._get_openmp_args
        maths = {op: icpp.CppOverrides.__dict__[op] for op in MATH_OPS}
    except (ImportError, AttributeError, KeyError) as exc:
        raise RuntimeError(f"this torch's inductor has no hook for the split-clang variant: {exc}") from None

    def simd_lines(self):
        out = lines(self)
        if out and self.parallel and not self.is_reduction and not getattr(self, "simd_vec", False) \
                and isinstance(out[0], str) and out[0].startswith("#pragma omp for") and "simd" not in out[0]:
            out = [out[0].replace("#pragma omp for", "#pragma omp for simd" + SCHEDULE, 1), *out[1:]]
        return out

    def clang_group(self, name=None):
        return kernel_source(group(self, name))

    def openmp_args(cpp_compiler):
        return [], [], [], [], list(OPENMP_LIBS), list(OPENMP_PASSTHROUGH)

    icpp.LoopLevel.lines = simd_lines
    icpp.CppOverrides.nextafter = staticmethod(lambda x, y: f"{NEXTAFTER}({x}, {y})")
    icpp.KernelGroup.codegen_group = clang_group
    cpp_builder._get_openmp_args = openmp_args
    for op in MATH_OPS:
        setattr(icpp.CppOverrides, op, staticmethod(
            (lambda op: lambda *a: f"mcrender_math::{op}({', '.join(str(x) for x in a)})")(op)))
    try:
        yield
    finally:
        for op, fn in maths.items():
            setattr(icpp.CppOverrides, op, fn)
        icpp.LoopLevel.lines = lines
        icpp.CppOverrides.nextafter = nextafter
        icpp.KernelGroup.codegen_group = group
        cpp_builder._get_openmp_args = openmp
