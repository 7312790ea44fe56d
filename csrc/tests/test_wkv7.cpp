// C++ tests of the WKV7 kernel, run by ctest: the op is registered with the dispatcher, the forward
// matches a plain scalar loop written from the recurrence, the backward matches central finite
// differences in every input (over several backward chunks), results do not depend on the thread count,
// and bad shapes, dtypes and non-finite values raise c10::Error naming the argument.
// No test framework: each check prints what failed and main() returns the number of failures.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <ATen/core/dispatch/Dispatcher.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "wkv7/wkv7.h"

namespace {

int failures = 0;

void expect(bool ok, const std::string& what) {
  std::printf("%s  %s\n", ok ? "ok  " : "FAIL", what.c_str());
  if (!ok) ++failures;
}

std::string sci(double x) {
  char text[32];
  std::snprintf(text, sizeof text, "%.1e", x);
  return text;
}

using Tensors = std::vector<at::Tensor>;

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

Tensors call(const char* name, const Tensors& in) {
  const auto op = c10::Dispatcher::singleton().findSchemaOrThrow(name, "");
  std::vector<c10::IValue> stack(in.begin(), in.end());
  op.callBoxed(&stack);
  Tensors out;
  for (auto& value : stack) out.push_back(value.toTensor());
  return out;
}

Tensors forward(const Tensors& in) { return call("drwkv::wkv7_forward", in); }

Tensors backward(const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
  Tensors all = in;
  all.push_back(gy);
  all.push_back(gs);
  return call("drwkv::wkv7_backward", all);
}

void check_forward(const std::string& what, const Tensors& in, double tol) {
  const Tensors got = forward(in), want = scalar_loops(in);
  const double ey = (got[0].to(at::kDouble) - want[0]).abs().max().item<double>();
  const double es = (got[1].to(at::kDouble) - want[1]).abs().max().item<double>();
  expect(ey <= tol && es <= tol, what + " (max |dy| = " + sci(ey) + ", |dstate| = " + sci(es) + ")");
}

// The loss is sum(gy * y) + sum(gs * state); a few coordinates of every input by central differences.
void check_backward(const std::string& what, const Tensors& in) {
  const Tensors out = forward(in);
  const at::Tensor gy = at::randn_like(out[0]), gs = at::randn_like(out[1]);
  const Tensors grads = backward(in, gy, gs);
  auto loss = [&](const Tensors& x) {
    const Tensors o = forward(x);
    return (o[0] * gy).sum().item<double>() + (o[1] * gs).sum().item<double>();
  };
  const double eps = 1e-6;
  double worst = 0;
  for (size_t i = 0; i < in.size(); ++i) {
    const int64_t n = in[i].numel();
    for (int64_t probe = 0; probe < std::min<int64_t>(n, 6); ++probe) {
      const int64_t j = (probe * 7919 + n / 2) % n;
      Tensors plus = in, minus = in;
      plus[i] = in[i].clone();
      minus[i] = in[i].clone();
      plus[i].view(-1)[j] += eps;
      minus[i].view(-1)[j] -= eps;
      const double numeric = (loss(plus) - loss(minus)) / (2 * eps);
      const double analytic = grads[i].reshape(-1)[j].item<double>();
      worst = std::max(worst, std::abs(numeric - analytic) / std::max(1.0, std::abs(numeric)));
    }
  }
  expect(worst < 1e-6, what + " (worst relative error " + sci(worst) + ")");
}

void check_thread_count_independence() {
  const Tensors in = inputs(3, 100, 3, 64, at::kFloat);
  const at::Tensor gy = at::randn({3, 100, 3, 64}), gs = at::randn({3, 3, 64, 64});
  std::vector<Tensors> runs;
  for (int threads : {1, 2}) {
    at::set_num_threads(threads);
    Tensors r = forward(in);
    for (auto& g : backward(in, gy, gs)) r.push_back(g);
    runs.push_back(r);
  }
  bool equal = true;
  for (size_t i = 0; i < runs[0].size(); ++i) equal = equal && at::equal(runs[0][i], runs[1][i]);
  expect(equal, "wkv7 forward and backward bitwise equal with 1 and 2 threads");
}

void check_rejects(const std::string& what, const std::string& name, const std::function<void()>& run) {
  try {
    run();
    expect(false, what + ": no error raised");
  } catch (const c10::Error& error) {
    const std::string message = error.what_without_backtrace();
    const std::string line = message.substr(0, message.find('\n'));
    expect(line.rfind("wkv7: " + name, 0) == 0, what + " raises: " + line);
  }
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
  check_forward("wkv7 forward float64 (2,9,2,5)", inputs(2, 9, 2, 5, at::kDouble), 1e-10);
  check_forward("wkv7 forward float64 (1,70,2,64)", inputs(1, 70, 2, 64, at::kDouble), 1e-10);
  check_forward("wkv7 forward float32 (1,7,1,64)", inputs(1, 7, 1, 64, at::kFloat), 1e-3);
  check_backward("wkv7 backward float64 vs finite differences", inputs(2, 5, 2, 3, at::kDouble));
  check_backward("wkv7 backward float64 over 3 chunks (T=140)", inputs(1, 140, 1, 2, at::kDouble));
  check_thread_count_independence();

  const Tensors in = inputs(1, 3, 2, 4, at::kFloat);
  auto with = [&](size_t index, const at::Tensor& replacement) {
    Tensors changed = in;
    changed[index] = replacement;
    return changed;
  };
  check_rejects("wkv7 with a 3-d r", "r", [&] { forward(with(0, in[0][0])); });
  check_rejects("wkv7 with a short a", "a", [&] { forward(with(4, in[4].narrow(3, 0, 3))); });
  check_rejects("wkv7 with a (B,H,N,N-1) state", "state", [&] { forward(with(6, in[6].narrow(3, 0, 3))); });
  check_rejects("wkv7 with a float64 k", "k", [&] { forward(with(2, in[2].to(at::kDouble))); });
  check_rejects("wkv7 with int tensors", "r", [&] {
    Tensors ints = in;
    for (auto& t : ints) t = t.to(at::kInt);
    forward(ints);
  });
  at::Tensor nan_w = in[1].clone();
  nan_w.view(-1)[5] = std::nan("");
  check_rejects("wkv7 with a NaN in w", "w", [&] { forward(with(1, nan_w)); });
  at::Tensor inf_state = in[6].clone();
  inf_state.view(-1)[0] = INFINITY;
  check_rejects("wkv7 with an infinite state", "state", [&] { forward(with(6, inf_state)); });

  std::printf("%d failure(s)\n", failures);
  return failures == 0 ? 0 : 1;
}
