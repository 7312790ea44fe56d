// C++ tests of the WKV7 kernel, run by ctest: the op is registered with the dispatcher, the forward
// matches a plain scalar loop written from the recurrence, the backward matches central finite
// differences in every input (over several backward chunks), results do not depend on the thread count,
// and bad shapes, dtypes and non-finite values raise c10::Error naming the argument.
#include <ATen/ATen.h>

#include <cmath>
#include <string>
#include <vector>

#include "tests/kernel_checks.h"
#include "wkv7/wkv7.h"

namespace {

using namespace kernel_checks;

// S_t = (diag(d_t) + b_t a_t^T) S_{t-1} + k_t v_t^T, y_t = S_t^T r_t, d = exp(-exp(w)); one element at a
// time in double, written independently of the kernel.
Tensors scalar_loops(const Tensors& in) {
  Tensors x;
  for (const auto& t : in) x.push_back(t.to(at::kDouble).contiguous());
  const int64_t B = x[0].size(0), T = x[0].size(1), H = x[0].size(2), N = x[0].size(3);
  auto R = x[0].accessor<double, 4>(), W = x[1].accessor<double, 4>(), K = x[2].accessor<double, 4>();
  auto V = x[3].accessor<double, 4>(), A = x[4].accessor<double, 4>(), Bv = x[5].accessor<double, 4>();
  at::Tensor y = at::zeros({B, T, H, N}, at::kDouble), s = x[6].clone();
  auto Y = y.accessor<double, 4>();
  auto S = s.accessor<double, 4>();
  std::vector<double> sa(N);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t h = 0; h < H; ++h)
      for (int64_t t = 0; t < T; ++t) {
        for (int64_t j = 0; j < N; ++j) {
          sa[j] = 0;
          for (int64_t i = 0; i < N; ++i) sa[j] += A[b][t][h][i] * S[b][h][i][j];
        }
        for (int64_t i = 0; i < N; ++i) {
          const double d = std::exp(-std::exp(W[b][t][h][i]));
          for (int64_t j = 0; j < N; ++j)
            S[b][h][i][j] = d * S[b][h][i][j] + Bv[b][t][h][i] * sa[j] + K[b][t][h][i] * V[b][t][h][j];
        }
        for (int64_t j = 0; j < N; ++j) {
          double acc = 0;
          for (int64_t i = 0; i < N; ++i) acc += R[b][t][h][i] * S[b][h][i][j];
          Y[b][t][h][j] = acc;
        }
      }
  return {y, s};
}

// (r, w, k, v, a, b, state) as RWKV-7 uses them: a = -kk, b = kk * iclr, kk a unit vector per head.
Tensors inputs(int64_t B, int64_t T, int64_t H, int64_t N, at::ScalarType dtype) {
  const auto opt = at::TensorOptions().dtype(at::kDouble);
  at::Tensor kk = at::randn({B, T, H, N}, opt);
  kk = kk / kk.norm(2, {-1}, true);
  Tensors in{at::randn({B, T, H, N}, opt) * 0.5, at::rand({B, T, H, N}, opt) * 3 - 2.5,
             at::randn({B, T, H, N}, opt) * 0.5, at::randn({B, T, H, N}, opt), -kk,
             kk * at::rand({B, T, H, N}, opt), at::randn({B, H, N, N}, opt) * 0.5};
  for (auto& t : in) t = t.to(dtype);
  return in;
}

Tensors forward(const Tensors& in) { return call_op("drwkv::wkv7_forward", in); }

Tensors backward(const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
  return call_backward("drwkv::wkv7_backward", in, gy, gs);
}

// The op's messages start with the op and the argument at fault ("wkv7: state must be ...").
std::function<bool(const std::string&)> names(const std::string& argument) {
  return [argument](const std::string& line) { return line.rfind("wkv7: " + argument, 0) == 0; };
}

}  // namespace

int main() {
  at::manual_seed(0);
  {
    const Tensors in = inputs(2, 5, 2, 4, at::kDouble);
    const auto direct = drwkv::wkv7_forward(in[0], in[1], in[2], in[3], in[4], in[5], in[6]);
    const Tensors dispatched = forward(in);
    expect(at::equal(std::get<0>(direct), dispatched[0]) && at::equal(std::get<1>(direct), dispatched[1]),
           "drwkv::wkv7_forward is registered with the dispatcher");
  }
  check_forward("wkv7 forward float64 (2,9,2,5)", forward, scalar_loops, inputs(2, 9, 2, 5, at::kDouble), 1e-10);
  check_forward("wkv7 forward float64 (1,70,2,64)", forward, scalar_loops, inputs(1, 70, 2, 64, at::kDouble), 1e-10);
  check_forward("wkv7 forward float32 (1,7,1,64)", forward, scalar_loops, inputs(1, 7, 1, 64, at::kFloat), 1e-3);
  const Probes probes{6, true};
  check_backward("wkv7 backward float64 vs finite differences", forward, backward, inputs(2, 5, 2, 3, at::kDouble),
                 probes);
  check_backward("wkv7 backward float64 over 3 chunks (T=140)", forward, backward, inputs(1, 140, 1, 2, at::kDouble),
                 probes);
  {
    const Tensors in = inputs(3, 100, 3, 64, at::kFloat);
    const at::Tensor gy = at::randn({3, 100, 3, 64}), gs = at::randn({3, 3, 64, 64});
    check_thread_count_independence("wkv7", forward, backward, in, gy, gs);
  }

  const Tensors in = inputs(1, 3, 2, 4, at::kFloat);
  auto with = [&](size_t index, const at::Tensor& replacement) {
    Tensors changed = in;
    changed[index] = replacement;
    return changed;
  };
  check_rejects("wkv7 with a 3-d r", [&] { forward(with(0, in[0][0])); }, names("r"));
  check_rejects("wkv7 with a short a", [&] { forward(with(4, in[4].narrow(3, 0, 3))); }, names("a"));
  check_rejects("wkv7 with a (B,H,N,N-1) state", [&] { forward(with(6, in[6].narrow(3, 0, 3))); }, names("state"));
  check_rejects("wkv7 with a float64 k", [&] { forward(with(2, in[2].to(at::kDouble))); }, names("k"));
  check_rejects(
      "wkv7 with int tensors",
      [&] {
        Tensors ints = in;
        for (auto& t : ints) t = t.to(at::kInt);
        forward(ints);
      },
      names("r"));
  at::Tensor nan_w = in[1].clone();
  nan_w.view(-1)[5] = std::nan("");
  check_rejects("wkv7 with a NaN in w", [&] { forward(with(1, nan_w)); }, names("w"));
  at::Tensor inf_state = in[6].clone();
  inf_state.view(-1)[0] = INFINITY;
  check_rejects("wkv7 with an infinite state", [&] { forward(with(6, inf_state)); }, names("state"));

  return report();
}
