// What the C++ kernel tests share: the failure count and its report, calling an op through the
// dispatcher (what torch.ops.drwkv.* calls), and the checks every WKV op gets: forward against scalar
// loops, backward against central finite differences, thread-count invariance and bad input raising
// c10::Error. No test framework: each check prints what failed and main() returns the number of failures.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <ATen/core/dispatch/Dispatcher.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

namespace kernel_checks {

using Tensors = std::vector<at::Tensor>;
using Forward = std::function<Tensors(const Tensors&)>;                      // inputs -> {y, state}
using Backward = std::function<Tensors(const Tensors&, const at::Tensor&, const at::Tensor&)>;  // -> grads

inline int failures = 0;

inline void expect(bool ok, const std::string& what) {
  std::printf("%s  %s\n", ok ? "ok  " : "FAIL", what.c_str());
  if (!ok) ++failures;
}

// What main() returns: 0 when every check passed.
inline int report() {
  std::printf("%d failure(s)\n", failures);
  return failures == 0 ? 0 : 1;
}

inline std::string sci(double x) {
  char text[32];
  std::snprintf(text, sizeof text, "%.1e", x);
  return text;
}

inline double max_abs_diff(const at::Tensor& a, const at::Tensor& b) {
  return (a.to(at::kDouble) - b.to(at::kDouble)).abs().max().item<double>();
}

// The op `name` (e.g. "drwkv::wkv4_forward") through the dispatcher, with every result a tensor.
inline Tensors call_op(const char* name, const Tensors& in) {
  const auto op = c10::Dispatcher::singleton().findSchemaOrThrow(name, "");
  std::vector<c10::IValue> stack(in.begin(), in.end());
  op.callBoxed(&stack);
  Tensors out;
  for (auto& value : stack) out.push_back(value.toTensor());
  return out;
}

// A backward op: the forward's inputs, then the gradients of y and of the final state.
inline Tensors call_backward(const char* name, const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
  Tensors all = in;
  all.push_back(gy);
  all.push_back(gs);
  return call_op(name, all);
}

inline void check_forward(const std::string& what, const Forward& op, const Forward& loops, const Tensors& in,
                          double tol) {
  const Tensors got = op(in), want = loops(in);
  const double ey = max_abs_diff(got[0], want[0]), es = max_abs_diff(got[1], want[1]);
  expect(ey <= tol && es <= tol, what + " (max |dy| = " + sci(ey) + ", |dstate| = " + sci(es) + ")");
}

// Which coordinates check_backward perturbs: up to `per_input` of every input, a prime stride apart,
// starting at its first element or at its middle one.
struct Probes {
  int64_t per_input = 5;
  bool from_middle = false;
};

// The loss is sum(gy * y) + sum(gs * state); a few coordinates of every input by central differences.
inline void check_backward(const std::string& what, const Forward& op, const Backward& backward, const Tensors& in,
                           Probes probes = {}) {
  const Tensors out = op(in);
  const at::Tensor gy = at::randn_like(out[0]), gs = at::randn_like(out[1]);
  const Tensors grads = backward(in, gy, gs);
  auto loss = [&](const Tensors& x) {
    const Tensors o = op(x);
    return (o[0] * gy).sum().item<double>() + (o[1] * gs).sum().item<double>();
  };
  const double eps = 1e-6;
  double worst = 0;
  for (size_t i = 0; i < in.size(); ++i) {
    const int64_t n = in[i].numel();
    for (int64_t probe = 0; probe < std::min<int64_t>(n, probes.per_input); ++probe) {
      const int64_t j = (probe * 7919 + (probes.from_middle ? n / 2 : 0)) % n;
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

// The forward's results and the backward's gradients must be bitwise equal with 1 and 2 threads.
inline void check_thread_count_independence(const std::string& what, const Forward& op, const Backward& backward,
                                            const Tensors& in, const at::Tensor& gy, const at::Tensor& gs) {
  std::vector<Tensors> runs;
  for (int threads : {1, 2}) {
    at::set_num_threads(threads);
    Tensors r = op(in);
    for (auto& g : backward(in, gy, gs)) r.push_back(g);
    runs.push_back(r);
  }
  bool equal = true;
  for (size_t i = 0; i < runs[0].size(); ++i) equal = equal && at::equal(runs[0][i], runs[1][i]);
  expect(equal, what + " forward and backward bitwise equal with 1 and 2 threads");
}

// `call` must raise c10::Error whose first line `names_the_cause` accepts.
inline void check_rejects(const std::string& what, const std::function<void()>& call,
                          const std::function<bool(const std::string& first_line)>& names_the_cause) {
  try {
    call();
    expect(false, what + ": no error raised");
  } catch (const c10::Error& error) {
    const std::string message = error.what_without_backtrace();
    const std::string line = message.substr(0, message.find('\n'));
    expect(names_the_cause(line), what + " raises: " + line);
  }
}

}  // namespace kernel_checks
