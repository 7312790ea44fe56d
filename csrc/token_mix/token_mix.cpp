// The fused token-shift mix of the RWKV blocks (see token_mix.h). Written as one pass because, at training
// shapes, the unfused form (shift, lerp with a (n,B,T,C) weight, its three-output backward and the
// broadcast reductions) re-reads and re-allocates (n,B,T,C) tensors several times and costs more than the
// matrix products it feeds. Work items are batch rows (each needs only its own row and prev[b]); the
// mix gradient is summed per row and then over rows in a fixed order, so results do not depend on the
// thread count.
#include "token_mix/token_mix.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <vector>

namespace drwkv {
namespace {

// A batch row of fewer than this many output elements is not worth a parallel region on its own
// (the recurrent inference step has T = 1 and must stay on the calling thread).
constexpr int64_t kParallelElements = int64_t(1) << 15;

void check_args(const char* op, const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix,
                const std::optional<at::Tensor>& lora) {
  TORCH_CHECK(x.device().is_cpu(), op, ": x must be a CPU tensor, got ", x.device());
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble, op,
              ": x must be float32 or float64, got ", x.scalar_type());
  TORCH_CHECK(x.dim() == 3, op, ": x must be (B,T,C), got ", x.sizes());
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2);
  TORCH_CHECK(mix.dim() == 2 && mix.size(1) == C, op, ": mix must be (n,C) with C = ", C, ", got ", mix.sizes());
  const int64_t n = mix.size(0);
  TORCH_CHECK(prev.sizes() == at::IntArrayRef({B, C}), op, ": prev must be (B,C) = (", B, ", ", C, "), got ",
              prev.sizes());
  std::vector<const at::Tensor*> others = {&prev, &mix};
  if (lora.has_value()) {
    TORCH_CHECK(lora->sizes() == at::IntArrayRef({n, B, T, C}), op, ": lora must be (n,B,T,C) = (", n, ", ", B,
                ", ", T, ", ", C, "), got ", lora->sizes());
    others.push_back(&*lora);
  }
  for (const at::Tensor* t : others) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == x.scalar_type(), op,
                ": every input must be a CPU tensor of x's dtype ", x.scalar_type());
  }
}

int64_t grain(int64_t per_row) { return std::max<int64_t>(1, kParallelElements / std::max<int64_t>(per_row, 1)); }

// Pointers of one backward call (contiguous tensors); lora and grad_lora are null without a lora.
template <typename scalar_t>
struct BackwardArgs {
  const scalar_t *X, *P, *M, *L, *G;
  scalar_t *GX, *GP, *GL, *PM;  // PM: the per-row partial sums of the mix gradient, (B, n, C)
  int64_t B, T, C, n;
};

// The backward of batch row b (every token of it); direct, shifted and d are scratch vectors of C each.
template <typename scalar_t>
void backward_row(const BackwardArgs<scalar_t>& args, int64_t b, std::vector<scalar_t>& direct,
                  std::vector<scalar_t>& shifted, std::vector<scalar_t>& d) {
  const scalar_t *X = args.X, *P = args.P, *M = args.M, *L = args.L, *G = args.G;
  scalar_t *GX = args.GX, *GP = args.GP, *GL = args.GL, *PM = args.PM;
  const int64_t T = args.T, C = args.C, n = args.n, plane = args.B * T * C;
  scalar_t* __restrict__ pm = PM + b * n * C;
  for (int64_t t = 0; t < T; ++t) {
    const int64_t row = (b * T + t) * C;
    const scalar_t* __restrict__ xt = X + row;
    const scalar_t* __restrict__ st = t > 0 ? xt - C : P + b * C;
    scalar_t* __restrict__ a = direct.data();   // d out / d x_t, summed over the n weights
    scalar_t* __restrict__ s = shifted.data();  // d out / d s_t
    scalar_t* __restrict__ dd = d.data();
    for (int64_t c = 0; c < C; ++c) {
      dd[c] = xt[c] - st[c];
      a[c] = 0;
      s[c] = 0;
    }
    for (int64_t i = 0; i < n; ++i) {
      const scalar_t* __restrict__ m = M + i * C;
      const scalar_t* __restrict__ gi = G + i * plane + row;
      scalar_t* __restrict__ pmi = pm + i * C;
      if (L) {
        const scalar_t* __restrict__ l = L + i * plane + row;
        // gl may be gi itself (token_mix_backward_inplace): each element of G is read here, once, before
        // its lora gradient overwrites it, so neither pointer is restrict.
        const scalar_t* gi_read = G + i * plane + row;
        scalar_t* gl = GL + i * plane + row;
        for (int64_t c = 0; c < C; ++c) {
          const scalar_t g = gi_read[c];
          const scalar_t gd = g * dd[c];
          a[c] += g * (m[c] - l[c]);
          s[c] += g;
          pmi[c] += gd;
          gl[c] = -gd;
        }
      } else {
        for (int64_t c = 0; c < C; ++c) {
          a[c] += gi[c] * m[c];
          s[c] += gi[c];
          pmi[c] += gi[c] * dd[c];
        }
      }
    }
    // s_t is x_{t-1} (prev at t = 0): its gradient, total minus the direct part, goes one row back.
    scalar_t* __restrict__ gxt = GX + row;
    scalar_t* __restrict__ back = t > 0 ? gxt - C : GP + b * C;
    for (int64_t c = 0; c < C; ++c) gxt[c] = a[c];
    if (t > 0) {
      for (int64_t c = 0; c < C; ++c) back[c] += s[c] - a[c];
    } else {
      for (int64_t c = 0; c < C; ++c) back[c] = s[c] - a[c];
    }
  }
}

}  // namespace

at::Tensor token_mix_forward(const at::Tensor& x_, const at::Tensor& prev_, const at::Tensor& mix_,
                             const std::optional<at::Tensor>& lora_) {
  check_args("token_mix", x_, prev_, mix_, lora_);
  const at::Tensor x = x_.contiguous(), prev = prev_.contiguous(), mix = mix_.contiguous();
  const at::Tensor lora = lora_.has_value() ? lora_->contiguous() : at::Tensor();
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2), n = mix.size(0);
  at::Tensor out = at::empty({n, B, T, C}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "token_mix", [&] {
    const scalar_t* X = x.data_ptr<scalar_t>();
    const scalar_t* P = prev.data_ptr<scalar_t>();
    const scalar_t* M = mix.data_ptr<scalar_t>();
    const scalar_t* L = lora.defined() ? lora.data_ptr<scalar_t>() : nullptr;
    scalar_t* O = out.data_ptr<scalar_t>();
    const int64_t plane = B * T * C;  // one weight's slice of out and lora
    at::parallel_for(0, B, grain(n * T * C), [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        for (int64_t t = 0; t < T; ++t) {
          const int64_t row = (b * T + t) * C;
          const scalar_t* __restrict__ xt = X + row;
          const scalar_t* __restrict__ st = t > 0 ? xt - C : P + b * C;
          for (int64_t i = 0; i < n; ++i) {
            const scalar_t* __restrict__ m = M + i * C;
            scalar_t* __restrict__ o = O + i * plane + row;
            if (L) {
              const scalar_t* __restrict__ l = L + i * plane + row;
              for (int64_t c = 0; c < C; ++c) o[c] = st[c] + (xt[c] - st[c]) * (m[c] - l[c]);
            } else {
              for (int64_t c = 0; c < C; ++c) o[c] = st[c] + (xt[c] - st[c]) * m[c];
            }
          }
        }
      }
    });
  });
  return out;
}

namespace {

// The backward with the lora gradient written to grad_lora (which may be grad_out itself); returns
// (grad_x, grad_prev, grad_mix).
std::tuple<at::Tensor, at::Tensor, at::Tensor> backward_into(const at::Tensor& x_,
                                                             const at::Tensor& prev_, const at::Tensor& mix_,
                                                             const std::optional<at::Tensor>& lora_,
                                                             const at::Tensor& g, at::Tensor& grad_lora) {
  const at::Tensor x = x_.contiguous(), prev = prev_.contiguous(), mix = mix_.contiguous();
  const at::Tensor lora = lora_.has_value() ? lora_->contiguous() : at::Tensor();
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2), n = mix.size(0);
  at::Tensor grad_x = at::empty_like(x), grad_prev = at::empty_like(prev);
  at::Tensor parts = at::zeros({B, n, C}, x.options());  // per-row sums of the mix gradient
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "token_mix_backward", [&] {
    const scalar_t* X = x.data_ptr<scalar_t>();
    const scalar_t* P = prev.data_ptr<scalar_t>();
    const scalar_t* M = mix.data_ptr<scalar_t>();
    const scalar_t* L = lora.defined() ? lora.data_ptr<scalar_t>() : nullptr;
    const scalar_t* G = g.data_ptr<scalar_t>();
    scalar_t* GX = grad_x.data_ptr<scalar_t>();
    scalar_t* GP = grad_prev.data_ptr<scalar_t>();
    scalar_t* GL = lora.defined() ? grad_lora.data_ptr<scalar_t>() : nullptr;
    scalar_t* PM = parts.data_ptr<scalar_t>();
    const BackwardArgs<scalar_t> args{X, P, M, L, G, GX, GP, GL, PM, B, T, C, n};
    at::parallel_for(0, B, grain(n * T * C), [&](int64_t b0, int64_t b1) {
      std::vector<scalar_t> direct(C), shifted(C), d(C);
      for (int64_t b = b0; b < b1; ++b) backward_row(args, b, direct, shifted, d);
    });
  });
  // Sum the rows' parts in order b = 0, 1, ...: a fixed order, whatever the thread count.
  at::Tensor grad_mix = at::zeros_like(mix);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "token_mix_sum", [&] {
    const scalar_t* PM = parts.data_ptr<scalar_t>();
    scalar_t* GM = grad_mix.data_ptr<scalar_t>();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t j = 0; j < n * C; ++j) GM[j] += PM[b * n * C + j];
  });
  return {grad_x, grad_prev, grad_mix};
}

void check_grad_out(const char* op, const at::Tensor& x, const at::Tensor& mix, const at::Tensor& grad_out) {
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2), n = mix.size(0);
  TORCH_CHECK(grad_out.sizes() == at::IntArrayRef({n, B, T, C}) && grad_out.scalar_type() == x.scalar_type(), op,
              ": grad_out must be (n,B,T,C) of x's dtype, got ", grad_out.sizes());
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> token_mix_backward(
    const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix, const std::optional<at::Tensor>& lora,
    const at::Tensor& grad_out) {
  check_args("token_mix_backward", x, prev, mix, lora);
  check_grad_out("token_mix_backward", x, mix, grad_out);
  at::Tensor grad_lora = lora.has_value() ? at::empty_like(lora->contiguous()) : at::empty({0}, x.options());
  auto [grad_x, grad_prev, grad_mix] = backward_into(x, prev, mix, lora,
                                                     grad_out.contiguous(), grad_lora);
  return {grad_x, grad_prev, grad_mix, grad_lora};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> token_mix_backward_inplace(
    const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix, const at::Tensor& lora,
    at::Tensor& grad_out) {
  check_args("token_mix_backward_inplace", x, prev, mix, lora);
  check_grad_out("token_mix_backward_inplace", x, mix, grad_out);
  TORCH_CHECK(grad_out.is_contiguous(), "token_mix_backward_inplace: grad_out must be contiguous");
  return backward_into(x, prev, mix, lora, grad_out, grad_out);
}

}  // namespace drwkv
