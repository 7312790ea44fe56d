// The fused GroupNorm + SiLU gate of the v5/v6 time mix (see norm_gate.h). torch's GroupNorm kernels are
// written for images (a few rows of many pixels); here every token is a row of only C channels in a
// handful of groups, and at the training shapes its backward alone cost more than the WKV forward. This
// makes one pass per row forward (statistics, affine map, gate) and one backward, recomputing the
// statistics from y instead of storing them. Rows are cut into fixed chunks whose partial sums of the
// weight and bias gradients are added in chunk order, so results do not depend on the thread count.
#include "norm_gate/norm_gate.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <Eigen/Core>

#include <cmath>
#include <vector>

namespace drwkv {
namespace {

constexpr int64_t kChunkRows = 64;  // rows per work item and per partial sum

void check_args(const char* op, const at::Tensor& y, const at::Tensor& g, const at::Tensor& weight,
                const at::Tensor& bias, int64_t groups) {
  TORCH_CHECK(y.device().is_cpu(), op, ": y must be a CPU tensor, got ", y.device());
  TORCH_CHECK(y.scalar_type() == at::kFloat || y.scalar_type() == at::kDouble, op,
              ": y must be float32 or float64, got ", y.scalar_type());
  TORCH_CHECK(y.dim() == 2, op, ": y must be (M,C), got ", y.sizes());
  const int64_t C = y.size(1);
  TORCH_CHECK(groups > 0 && C % groups == 0, op, ": C = ", C, " must be a multiple of groups = ", groups);
  TORCH_CHECK(g.sizes() == y.sizes(), op, ": g must be (M,C) like y = ", y.sizes(), ", got ", g.sizes());
  TORCH_CHECK(weight.dim() == 1 && weight.size(0) == C && bias.dim() == 1 && bias.size(0) == C, op,
              ": weight and bias must be (C,) with C = ", C, ", got ", weight.sizes(), " and ", bias.sizes());
  for (const at::Tensor* t : {&g, &weight, &bias}) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == y.scalar_type(), op,
                ": every input must be a CPU tensor of y's dtype ", y.scalar_type());
  }
}

// Per-thread scratch rows are Eigen arrays (aligned): Eigen's vectorised exp would otherwise peel
// scalar (libm) iterations up to the first aligned element, so a row's sigmoid would depend on where the
// allocator put the scratch, and repeated calls could differ in the last bit.
template <typename scalar_t>
using Scratch = Eigen::Array<scalar_t, Eigen::Dynamic, 1>;
template <typename scalar_t>
using ConstRow = Eigen::Map<const Eigen::Array<scalar_t, Eigen::Dynamic, 1>>;

// Sum of f(i) for i < n in a fixed order: 8 interleaved partial sums, then a fixed tree. The compiler
// vectorises it without reassociating (unlike `omp simd reduction`, whose alignment peel changes the
// order of the additions with the address of the data), so results do not depend on where buffers are.
template <typename scalar_t, typename F>
inline scalar_t ordered_sum(int64_t n, F f) {
  scalar_t acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + 8 <= n; i += 8)
    for (int l = 0; l < 8; ++l) acc[l] += f(i + l);
  for (; i < n; ++i) acc[0] += f(i);
  return ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
}

// Mean and 1 / sqrt(variance + eps) of n values (two passes: no cancellation).
template <typename scalar_t>
inline void moments(const scalar_t* x, int64_t n, double eps, scalar_t& mean, scalar_t& rstd) {
  mean = ordered_sum<scalar_t>(n, [&](int64_t i) { return x[i]; }) / scalar_t(n);
  const scalar_t m = mean;
  const scalar_t q = ordered_sum<scalar_t>(n, [&](int64_t i) { return (x[i] - m) * (x[i] - m); });
  rstd = scalar_t(1) / std::sqrt(q / scalar_t(n) + scalar_t(eps));
}

// Forward of rows m0..m1 (sig: C scratch values).
template <typename scalar_t>
void forward_rows(const scalar_t* Y, const scalar_t* G, const scalar_t* W, const scalar_t* Bi, scalar_t* O, int64_t C,
                  int64_t groups, double eps, int64_t m0, int64_t m1, Scratch<scalar_t>& sig_row) {
  scalar_t* __restrict__ sig = sig_row.data();
  const int64_t N = C / groups;
  for (int64_t m = m0; m < m1; ++m) {
    const scalar_t* __restrict__ yr = Y + m * C;
    const scalar_t* __restrict__ gr = G + m * C;
    scalar_t* __restrict__ o = O + m * C;
    sig_row = scalar_t(1) / (scalar_t(1) + (-ConstRow<scalar_t>(gr, C)).exp());
    for (int64_t h = 0; h < groups; ++h) {
      const int64_t c0 = h * N;
      scalar_t mean, rstd;
      moments(yr + c0, N, eps, mean, rstd);
#pragma omp simd
      for (int64_t c = c0; c < c0 + N; ++c) o[c] = ((yr[c] - mean) * rstd * W[c] + Bi[c]) * gr[c] * sig[c];
    }
  }
}

// Backward of rows m0..m1: grad_y, grad_g, and the rows' sums of the weight and bias gradients added to
// dw, db. Scratch: sig, n, d of C each.
template <typename scalar_t>
void backward_rows(const scalar_t* Y, const scalar_t* G, const scalar_t* W, const scalar_t* Bi, const scalar_t* GO,
                   scalar_t* GY, scalar_t* GG, scalar_t* __restrict__ dw, scalar_t* __restrict__ db, int64_t C,
                   int64_t groups, double eps, int64_t m0, int64_t m1, Scratch<scalar_t>& sig_row,
                   scalar_t* __restrict__ n, scalar_t* __restrict__ d) {
  scalar_t* __restrict__ sig = sig_row.data();
  const int64_t N = C / groups;
  for (int64_t m = m0; m < m1; ++m) {
    const scalar_t* __restrict__ yr = Y + m * C;
    const scalar_t* __restrict__ gr = G + m * C;
    const scalar_t* __restrict__ gor = GO + m * C;
    scalar_t* __restrict__ gy = GY + m * C;
    scalar_t* __restrict__ gg = GG + m * C;
    sig_row = scalar_t(1) / (scalar_t(1) + (-ConstRow<scalar_t>(gr, C)).exp());
    for (int64_t h = 0; h < groups; ++h) {
      const int64_t c0 = h * N, c1 = c0 + N;
      scalar_t mean, rstd;
      moments(yr + c0, N, eps, mean, rstd);
#pragma omp simd
      for (int64_t c = c0; c < c1; ++c) {
        n[c] = (yr[c] - mean) * rstd;
        const scalar_t a = n[c] * W[c] + Bi[c];
        const scalar_t da = gor[c] * gr[c] * sig[c];  // d out / d a = grad * silu(g)
        gg[c] = gor[c] * a * sig[c] * (scalar_t(1) + gr[c] * (scalar_t(1) - sig[c]));  // grad * a * silu'(g)
        dw[c] += da * n[c];
        db[c] += da;
        d[c] = da * W[c];
      }
      const scalar_t* dg = d + c0;
      const scalar_t* ng = n + c0;
      const scalar_t mean_dn = ordered_sum<scalar_t>(N, [&](int64_t i) { return dg[i]; }) / scalar_t(N);
      const scalar_t mean_dnn = ordered_sum<scalar_t>(N, [&](int64_t i) { return dg[i] * ng[i]; }) / scalar_t(N);
#pragma omp simd
      for (int64_t c = c0; c < c1; ++c) gy[c] = rstd * (d[c] - mean_dn - n[c] * mean_dnn);
    }
  }
}

}  // namespace

at::Tensor group_norm_gate_forward(const at::Tensor& y_, const at::Tensor& g_, const at::Tensor& weight_,
                                   const at::Tensor& bias_, int64_t groups, double eps) {
  check_args("group_norm_gate", y_, g_, weight_, bias_, groups);
  const at::Tensor y = y_.contiguous(), g = g_.contiguous(), weight = weight_.contiguous(),
                   bias = bias_.contiguous();
  const int64_t M = y.size(0), C = y.size(1);
  at::Tensor out = at::empty({M, C}, y.options());
  AT_DISPATCH_FLOATING_TYPES(y.scalar_type(), "group_norm_gate", [&] {
    const scalar_t* Y = y.data_ptr<scalar_t>();
    const scalar_t* G = g.data_ptr<scalar_t>();
    const scalar_t* W = weight.data_ptr<scalar_t>();
    const scalar_t* Bi = bias.data_ptr<scalar_t>();
    scalar_t* O = out.data_ptr<scalar_t>();
    at::parallel_for(0, M, kChunkRows, [&](int64_t m0, int64_t m1) {
      Scratch<scalar_t> sig(C);
      forward_rows(Y, G, W, Bi, O, C, groups, eps, m0, m1, sig);
    });
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> group_norm_gate_backward(
    const at::Tensor& y_, const at::Tensor& g_, const at::Tensor& weight_, const at::Tensor& bias_, int64_t groups,
    double eps, const at::Tensor& grad_out_) {
  check_args("group_norm_gate_backward", y_, g_, weight_, bias_, groups);
  TORCH_CHECK(grad_out_.sizes() == y_.sizes() && grad_out_.scalar_type() == y_.scalar_type(),
              "group_norm_gate_backward: grad_out must be (M,C) of y's dtype, got ", grad_out_.sizes());
  const at::Tensor y = y_.contiguous(), g = g_.contiguous(), weight = weight_.contiguous(),
                   bias = bias_.contiguous(), go = grad_out_.contiguous();
  const int64_t M = y.size(0), C = y.size(1);
  const int64_t chunks = (M + kChunkRows - 1) / kChunkRows;
  at::Tensor grad_y = at::empty_like(y), grad_g = at::empty_like(g);
  at::Tensor parts = at::zeros({std::max<int64_t>(chunks, 1), 2, C}, y.options());  // per chunk: dweight, dbias
  AT_DISPATCH_FLOATING_TYPES(y.scalar_type(), "group_norm_gate_backward", [&] {
    const scalar_t* Y = y.data_ptr<scalar_t>();
    const scalar_t* G = g.data_ptr<scalar_t>();
    const scalar_t* W = weight.data_ptr<scalar_t>();
    const scalar_t* Bi = bias.data_ptr<scalar_t>();
    const scalar_t* GO = go.data_ptr<scalar_t>();
    scalar_t* GY = grad_y.data_ptr<scalar_t>();
    scalar_t* GG = grad_g.data_ptr<scalar_t>();
    scalar_t* P = parts.data_ptr<scalar_t>();
    at::parallel_for(0, chunks, 1, [&](int64_t k0, int64_t k1) {
      Scratch<scalar_t> sig(C);
      std::vector<scalar_t> n(C), d(C);
      for (int64_t k = k0; k < k1; ++k) {
        scalar_t* dw = P + k * 2 * C;
        backward_rows(Y, G, W, Bi, GO, GY, GG, dw, dw + C, C, groups, eps, k * kChunkRows,
                      std::min(M, (k + 1) * kChunkRows), sig, n.data(), d.data());
      }
    });
  });
  // The chunks' parts in chunk order: a fixed order, whatever the thread count.
  at::Tensor grad_weight = at::zeros_like(weight), grad_bias = at::zeros_like(bias);
  AT_DISPATCH_FLOATING_TYPES(y.scalar_type(), "group_norm_gate_sum", [&] {
    const scalar_t* P = parts.data_ptr<scalar_t>();
    scalar_t* SW = grad_weight.data_ptr<scalar_t>();
    scalar_t* SB = grad_bias.data_ptr<scalar_t>();
    for (int64_t k = 0; k < chunks; ++k) {
      for (int64_t c = 0; c < C; ++c) SW[c] += P[k * 2 * C + c];
      for (int64_t c = 0; c < C; ++c) SB[c] += P[k * 2 * C + C + c];
    }
  });
  return {grad_y, grad_g, grad_weight, grad_bias};
}

}  // namespace drwkv
