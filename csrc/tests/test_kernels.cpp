// C++ tests of drwkv's kernels, run by ctest: the ops are registered with the dispatcher, the forwards match
// plain scalar loops written from the math in docs/kernels.md, the backwards match central finite
// differences, results do not depend on the thread count, and bad shapes raise c10::Error instead of crashing.
#include <ATen/ATen.h>

#include <cmath>
#include <string>

#include "tests/kernel_checks.h"
#include "wkv4/wkv4.h"

namespace {

using namespace kernel_checks;

// ---------------------------------------------------------------------------------------------------
// Scalar references, written independently of the kernels (double precision, one element at a time)
// ---------------------------------------------------------------------------------------------------
Tensors wkv4_loops(const Tensors& in) {
  const at::Tensor k = in[0].to(at::kDouble).contiguous(), v = in[1].to(at::kDouble).contiguous(),
                   w = in[2].to(at::kDouble), u = in[3].to(at::kDouble), s0 = in[4].to(at::kDouble);
  const int64_t B = k.size(0), T = k.size(1), C = k.size(2);
  at::Tensor y = at::zeros({B, T, C}, at::kDouble), s = s0.clone();
  auto K = k.accessor<double, 3>(), V = v.accessor<double, 3>(), Y = y.accessor<double, 3>();
  auto S = s.accessor<double, 3>();
  auto W = w.accessor<double, 1>(), U = u.accessor<double, 1>();
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t c = 0; c < C; ++c) {
      double aa = S[b][0][c], bb = S[b][1][c], pp = S[b][2][c];
      const double lw = -std::exp(W[c]);
      for (int64_t t = 0; t < T; ++t) {
        const double kt = K[b][t][c], vt = V[b][t][c];
        double q = std::max(pp, U[c] + kt);
        double e1 = std::exp(pp - q), e2 = std::exp(U[c] + kt - q);
        Y[b][t][c] = (e1 * aa + e2 * vt) / (e1 * bb + e2);
        q = std::max(pp + lw, kt);
        e1 = std::exp(pp + lw - q);
        e2 = std::exp(kt - q);
        aa = e1 * aa + e2 * vt;
        bb = e1 * bb + e2;
        pp = q;
      }
      S[b][0][c] = aa;
      S[b][1][c] = bb;
      S[b][2][c] = pp;
    }
  }
  return {y.to(in[1].scalar_type()), s.to(in[4].scalar_type())};
}

// v5 (w per head, shape (H,N)) and v6 (w per token, shape (B,T,H,N)); state (B,H,N,N), key index first.
Tensors matrix_state_loops(const Tensors& in, bool w_per_token) {
  const at::Tensor r = in[0].to(at::kDouble), k = in[1].to(at::kDouble), v = in[2].to(at::kDouble),
                   u = in[4].to(at::kDouble), s0 = in[5].to(at::kDouble);
  const at::Tensor w = w_per_token ? in[3].to(at::kDouble) : in[3].to(at::kDouble).expand(r.sizes()).contiguous();
  const int64_t B = r.size(0), T = r.size(1), H = r.size(2), N = r.size(3);
  at::Tensor y = at::zeros({B, T, H, N}, at::kDouble), s = s0.clone();
  auto R = r.accessor<double, 4>(), K = k.accessor<double, 4>(), V = v.accessor<double, 4>();
  auto Wd = w.accessor<double, 4>(), Y = y.accessor<double, 4>(), S = s.accessor<double, 4>();
  auto U = u.accessor<double, 2>();
  for (int64_t b = 0; b < B; ++b)
    for (int64_t h = 0; h < H; ++h)
      for (int64_t t = 0; t < T; ++t) {
        for (int64_t j = 0; j < N; ++j) {
          double acc = 0;
          for (int64_t i = 0; i < N; ++i) acc += R[b][t][h][i] * (U[h][i] * K[b][t][h][i] * V[b][t][h][j] + S[b][h][i][j]);
          Y[b][t][h][j] = acc;
        }
        for (int64_t i = 0; i < N; ++i) {
          const double decay = std::exp(-std::exp(Wd[b][t][h][i]));
          for (int64_t j = 0; j < N; ++j) S[b][h][i][j] = decay * S[b][h][i][j] + K[b][t][h][i] * V[b][t][h][j];
        }
      }
  return {y.to(in[2].scalar_type()), s.to(in[5].scalar_type())};
}

// ---------------------------------------------------------------------------------------------------
// Inputs and the ops through the dispatcher (what torch.ops.drwkv.* calls)
// ---------------------------------------------------------------------------------------------------
Tensors wkv4_inputs(int64_t B, int64_t T, int64_t C, at::ScalarType dtype) {
  const auto opt = at::TensorOptions().dtype(at::kDouble);
  at::Tensor state = at::stack({at::randn({B, C}, opt), at::rand({B, C}, opt) + 0.1, at::randn({B, C}, opt)}, 1);
  Tensors in{at::randn({B, T, C}, opt) * 2, at::randn({B, T, C}, opt), at::randn({C}, opt), at::randn({C}, opt), state};
  for (auto& t : in) t = t.to(dtype);
  return in;
}

Tensors matrix_inputs(int64_t B, int64_t T, int64_t H, int64_t N, bool w_per_token, at::ScalarType dtype) {
  const auto opt = at::TensorOptions().dtype(dtype);
  at::Tensor w = w_per_token ? at::rand({B, T, H, N}, opt) * 3 - 2 : at::rand({H, N}, opt) * 3 - 2;
  return {at::randn({B, T, H, N}, opt) * 0.5, at::randn({B, T, H, N}, opt) * 0.5, at::randn({B, T, H, N}, opt),
          w, at::randn({H, N}, opt), at::randn({B, H, N, N}, opt)};
}

// The kernels' messages name their op ("wkv4: ...", "wkv6: ...").
bool names_a_wkv_op(const std::string& line) { return line.find("wkv") != std::string::npos; }

}  // namespace

int main() {
  at::manual_seed(0);
  const Forward wkv4 = [](const Tensors& in) { return call_op("drwkv::wkv4_forward", in); };
  const Backward wkv4_bwd = [](const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
    return call_backward("drwkv::wkv4_backward", in, gy, gs);
  };
  const Forward wkv5 = [](const Tensors& in) { return call_op("drwkv::wkv5_forward", in); };
  const Backward wkv5_bwd = [](const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
    return call_backward("drwkv::wkv5_backward", in, gy, gs);
  };
  const Forward wkv6 = [](const Tensors& in) { return call_op("drwkv::wkv6_forward", in); };
  const Backward wkv6_bwd = [](const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
    return call_backward("drwkv::wkv6_backward", in, gy, gs);
  };
  const Forward wkv5_loops = [](const Tensors& in) { return matrix_state_loops(in, false); };
  const Forward wkv6_loops = [](const Tensors& in) { return matrix_state_loops(in, true); };

  // The dispatcher entry and the C++ function are the same kernel.
  {
    const Tensors in = wkv4_inputs(2, 5, 7, at::kDouble);
    const auto direct = drwkv::wkv4_forward(in[0], in[1], in[2], in[3], in[4]);
    const Tensors dispatched = wkv4(in);
    expect(at::equal(std::get<0>(direct), dispatched[0]) && at::equal(std::get<1>(direct), dispatched[1]),
           "drwkv::wkv4_forward is registered with the dispatcher");
  }

  check_forward("wkv4 forward float64 (3,37,70)", wkv4, wkv4_loops, wkv4_inputs(3, 37, 70, at::kDouble), 1e-12);
  check_forward("wkv4 forward float32 (2,50,129)", wkv4, wkv4_loops, wkv4_inputs(2, 50, 129, at::kFloat), 1e-4);
  check_forward("wkv4 forward T=1 (1,1,5)", wkv4, wkv4_loops, wkv4_inputs(1, 1, 5, at::kDouble), 1e-12);
  check_backward("wkv4 backward float64 vs finite differences", wkv4, wkv4_bwd, wkv4_inputs(2, 6, 5, at::kDouble));

  check_forward("wkv5 forward float64 (2,9,2,5)", wkv5, wkv5_loops, matrix_inputs(2, 9, 2, 5, false, at::kDouble), 1e-10);
  check_forward("wkv5 forward float32 (1,7,1,64)", wkv5, wkv5_loops, matrix_inputs(1, 7, 1, 64, false, at::kFloat), 1e-3);
  check_backward("wkv5 backward float64 vs finite differences", wkv5, wkv5_bwd,
                 matrix_inputs(2, 5, 2, 3, false, at::kDouble));
  check_forward("wkv6 forward float64 (2,9,2,5)", wkv6, wkv6_loops, matrix_inputs(2, 9, 2, 5, true, at::kDouble), 1e-10);
  check_forward("wkv6 forward float32 (1,7,1,64)", wkv6, wkv6_loops, matrix_inputs(1, 7, 1, 64, true, at::kFloat), 1e-3);
  check_backward("wkv6 backward float64 vs finite differences", wkv6, wkv6_bwd,
                 matrix_inputs(2, 5, 2, 3, true, at::kDouble));

  {
    const Tensors in = wkv4_inputs(8, 50, 150, at::kFloat);
    const at::Tensor gy = at::randn({8, 50, 150}), gs = at::randn({8, 3, 150});
    check_thread_count_independence("wkv4", wkv4, wkv4_bwd, in, gy, gs);
  }

  {
    const Tensors in = wkv4_inputs(2, 4, 3, at::kFloat);
    check_rejects("wkv4 with a 2-d k", [&] { wkv4({in[0][0], in[1], in[2], in[3], in[4]}); }, names_a_wkv_op);
    check_rejects("wkv4 with a (B,2,C) state", [&] { wkv4({in[0], in[1], in[2], in[3], in[4].narrow(1, 0, 2)}); },
                  names_a_wkv_op);
    check_rejects("wkv4 with mixed dtypes", [&] { wkv4({in[0], in[1].to(at::kDouble), in[2], in[3], in[4]}); },
                  names_a_wkv_op);
    const Tensors m = matrix_inputs(1, 3, 2, 4, true, at::kFloat);
    check_rejects("wkv6 with a (H,N) w", [&] { wkv6({m[0], m[1], m[2], m[4], m[4], m[5]}); }, names_a_wkv_op);
    check_rejects(
        "wkv5 with int tensors",
        [&] {
          Tensors ints = matrix_inputs(1, 3, 2, 4, false, at::kFloat);
          for (auto& t : ints) t = t.to(at::kInt);
          wkv5(ints);
        },
        names_a_wkv_op);
  }

  return report();
}
