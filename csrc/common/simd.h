// SIMD vectors for the kernels' register-blocked loops (the WKV5/WKV6 pair scans, the fused step's matmul),
// and the vector width WKV7's own lanes (wkv7/kernel.h) are sized by.
#pragma once

#include <cstddef>
#include <cstdint>
#include <utility>

namespace drwkv {

// SIMD vectors as GCC/Clang vector extensions: the compiler maps them onto the widest registers of the
// target (-march=native), and for a compile-time head size a whole row of the state, of y or of v
// lives in a few registers. Only used when the head size is a small multiple of the vector width.
#if defined(__AVX512F__)
constexpr int kVecBytes = 64;
#elif defined(__AVX__)
constexpr int kVecBytes = 32;
#else
constexpr int kVecBytes = 16;
#endif

template <typename scalar_t>
struct Simd {
  typedef scalar_t vec __attribute__((vector_size(kVecBytes)));
  static constexpr int lanes = kVecBytes / int(sizeof(scalar_t));
  static inline vec load(const scalar_t* p) {
    vec x;
    __builtin_memcpy(&x, p, sizeof(vec));
    return x;
  }
  static inline void store(scalar_t* p, vec x) { __builtin_memcpy(p, &x, sizeof(vec)); }
  // a - 0 is exactly a (also for -0 and NaN), so unlike a + 0 the compiler folds it: one broadcast.
  static inline vec splat(scalar_t a) { return a - vec{}; }

  // Row sums of `lanes` rows at once. merge(a, b) takes two vectors that each hold R rows' partial
  // sums (lanes / R consecutive lanes per row) and returns one holding 2R rows (a's, then b's) with
  // half as many partials each, by adding the lower and upper half of every row's lanes. Applied as a
  // binary tree over `lanes` rows it ends with one sum per lane, in row order: about 3 instructions per
  // row instead of a full horizontal sum (and a store-to-load round trip) for every row.
  template <int R>
  static inline vec merge(vec a, vec b) {
    return merge_impl<R>(a, b, std::make_index_sequence<lanes>{});
  }

 private:
  template <int R, bool UPPER>
  static constexpr int merge_source(int out) {
    constexpr int P = lanes / R;  // partials per row in the inputs
    const int row = out / (P / 2), part = out % (P / 2) + (UPPER ? P / 2 : 0);
    return row < R ? row * P + part : lanes + (row - R) * P + part;
  }
  template <int R, size_t... I>
  static inline vec merge_impl(vec a, vec b, std::index_sequence<I...>) {
#if defined(__clang__) || __GNUC__ >= 12
    return __builtin_shufflevector(a, b, merge_source<R, false>(I)...) +
           __builtin_shufflevector(a, b, merge_source<R, true>(I)...);
#else  // older GCC: no __builtin_shufflevector; same result lane by lane
    auto lane = [&](int src) { return src < lanes ? a[src] : b[src - lanes]; };
    return vec{(lane(merge_source<R, false>(I)) + lane(merge_source<R, true>(I)))...};
#endif
  }

 public:
  // Sum of the lanes as a tree: add the upper half onto the lower half until one lane is left
  // (log2(lanes) register-wide adds instead of lanes scalar ones).
  static inline scalar_t sum(vec x) { return half_sum<kVecBytes>(x); }

 private:
  template <int Bytes>
  struct Part {
    typedef scalar_t type __attribute__((vector_size(Bytes)));
  };
  template <int Bytes>
  static inline scalar_t half_sum(typename Part<Bytes>::type x) {
    if constexpr (Bytes == int(sizeof(scalar_t))) {
      return x[0];
    } else {
      typename Part<Bytes / 2>::type lo, hi;
      __builtin_memcpy(&lo, &x, Bytes / 2);
      __builtin_memcpy(&hi, reinterpret_cast<const char*>(&x) + Bytes / 2, Bytes / 2);
      return half_sum<Bytes / 2>(lo + hi);
    }
  }
};

}  // namespace drwkv
