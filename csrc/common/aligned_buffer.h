// Per-thread scratch memory of the kernels, aligned to cache lines.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <new>

namespace drwkv {

// A zero-initialised, 64-byte aligned array: Eigen's vectorised exp peels scalar iterations (libm calls)
// until its destination is aligned, so per-step buffers must start on a cache line.
template <typename scalar_t>
class AlignedBuffer {
 public:
  explicit AlignedBuffer(int64_t n) : size_(round_up(n)) {
    data_ = static_cast<scalar_t*>(std::aligned_alloc(64, std::max<int64_t>(size_, 1) * sizeof(scalar_t)));
    if (data_ == nullptr) throw std::bad_alloc();
    std::fill(data_, data_ + size_, scalar_t(0));
  }
  AlignedBuffer(AlignedBuffer&& other) noexcept : data_(other.data_), size_(other.size_) { other.data_ = nullptr; }
  AlignedBuffer(const AlignedBuffer&) = delete;
  AlignedBuffer& operator=(const AlignedBuffer&) = delete;
  ~AlignedBuffer() { std::free(data_); }
  scalar_t* data() const { return data_; }
  // Sizes rounded up to whole cache lines, so that consecutive pieces of one buffer stay aligned.
  static int64_t round_up(int64_t n) {
    constexpr int64_t line = 64 / sizeof(scalar_t);
    return (n + line - 1) / line * line;
  }

 private:
  scalar_t* data_;
  int64_t size_;
};

}  // namespace drwkv
