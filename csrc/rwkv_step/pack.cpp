// Packing for the fused step (rwkv_pack): every parameter, checked for its shape in the order
// drwkv/ops/rwkv_step/op.py lists them, copied into the layout of layout.h.
#include <ATen/Dispatch.h>

#include <algorithm>
#include <vector>

#include "rwkv_step/layout.h"
#include "rwkv_step/pack.h"
#include "rwkv_step/rwkv_step.h"

namespace drwkv {
namespace fused_step {
namespace {

// Copies the parameters, in packing order, into the packed values (`dst`), checking each one's shape.
template <typename T>
class Packer {
 public:
  Packer(at::TensorList params, const Dims& d, const Layout& l, T* dst) : params_(params), d_(d), l_(l), dst_(dst) {}

  void run() {
    embedding_and_head();
    for (size_t i = 0; i < l_.layers.size(); ++i) {
      const LayerLayout& y = l_.layers[i];
      copy(take("ln1.weight", {d_.C}), y.ln1_w);
      copy(take("ln1.bias", {d_.C}), y.ln1_b);
      if (d_.version == 7)
        time_mix7(y, i == 0);
      else
        time_mix456(y);
      channel_mix(y);
    }
    TORCH_CHECK_VALUE(next_ == params_.size(), "rwkv_pack: got ", params_.size(), " parameters, expected ", next_);
  }

 private:
  // Embedding: return_proj, state_proj, action_proj (Linear: weight (out, in)), timestep table, LayerNorm.
  void embedding_and_head() {
    const int64_t C = d_.C;
    copy(take("embedding.return_proj.weight", {C, 1}), l_.ret_w);
    copy(take("embedding.return_proj.bias", {C}), l_.ret_b);
    linear(take("embedding.state_proj.weight", {C, d_.S}), l_.state_in);
    copy(take("embedding.state_proj.bias", {C}), l_.state_b);
    linear(take("embedding.action_proj.weight", {C, d_.A}), l_.act_in);
    copy(take("embedding.action_proj.bias", {C}), l_.act_b);
    copy(take("embedding.timestep.weight", {d_.E, C}), l_.time);
    copy(take("embedding.norm.weight", {C}), l_.emb_w);
    copy(take("embedding.norm.bias", {C}), l_.emb_b);
    copy(take("head.norm.weight", {C}), l_.head_w);
    copy(take("head.norm.bias", {C}), l_.head_b);
    linear(take("head.proj.weight", {d_.A, C}), l_.head);
    copy(take("head.proj.bias", {d_.A}), l_.out_b);
  }

  void time_mix456(const LayerLayout& y) {
    const int64_t C = d_.C, H = d_.H, N = d_.N, R = d_.R;
    if (d_.version == 4) {
      copy(take("att.mix", {3, 1, C}), y.mix);
      copy(take("att.time_decay", {C}), y.decay);
      copy(take("att.time_first", {C}), y.first);
      stacked(take("att.kvr.weight", {3, C, C}), y.proj, 3);
      linear(take("att.output.weight", {C, C}), y.out);
      return;
    }
    if (d_.version == 5) {
      copy(take("att.mix", {4, 1, C}), y.mix);
      copy(take("att.time_decay", {H, N}), y.decay);
    } else {
      copy(take("att.mix_x", {C}), y.mix_x);
      copy(take("att.mix", {5, 1, C}), y.mix);
      plain(take("att.mix_w1", {C, 5 * R}), y.lora_a);
      stacked(take("att.mix_w2", {5, R, C}), y.lora_b, 5);
      copy(take("att.time_decay", {C}), y.decay);
      plain(take("att.decay_w1", {C, d_.D}), y.decay_a);
      plain(take("att.decay_w2", {d_.D, C}), y.decay_b);
    }
    copy(take("att.time_first", {H, N}), y.first);
    stacked(take("att.rkvg.weight", {4, C, C}), y.proj, 4);
    copy(take("att.ln_x.weight", {C}), y.lnx_w);
    copy(take("att.ln_x.bias", {C}), y.lnx_b);
    linear(take("att.output.weight", {C, C}), y.out);
  }

  // x070 (drwkv/models/rwkv7.py): the low-rank maps are (in, out) Parameters, the output too.
  void time_mix7(const LayerLayout& y, bool first_layer) {
    const int64_t C = d_.C;
    copy(take("att.mix", {6, 1, C}), y.mix);
    copy(take("att.w0", {C}), y.decay);
    plain(take("att.w1", {C, d_.D}), y.decay_a);
    plain(take("att.w2", {d_.D, C}), y.decay_b);
    copy(take("att.a0", {C}), y.iclr0);
    plain(take("att.a1", {C, d_.iclr_rank}), y.iclr_a);
    plain(take("att.a2", {d_.iclr_rank, C}), y.iclr_b);
    if (!first_layer) {
      copy(take("att.v0", {C}), y.value0);
      plain(take("att.v1", {C, d_.value_rank}), y.value_a);
      plain(take("att.v2", {d_.value_rank, C}), y.value_b);
    }
    plain(take("att.g1", {C, d_.gate_rank}), y.gate_a);
    plain(take("att.g2", {d_.gate_rank, C}), y.gate_b);
    copy(take("att.k_k", {C}), y.k_k);
    copy(take("att.k_a", {C}), y.k_a);
    copy(take("att.r_k", {d_.H, d_.N}), y.r_k);
    stacked(take("att.rkv.weight", {3, C, C}), y.proj, 3);
    copy(take("att.ln_x.weight", {C}), y.lnx_w);
    copy(take("att.ln_x.bias", {C}), y.lnx_b);
    plain(take("att.output", {C, C}), y.out);
  }

  void channel_mix(const LayerLayout& y) {
    const int64_t C = d_.C;
    copy(take("ln2.weight", {C}), y.ln2_w);
    copy(take("ln2.bias", {C}), y.ln2_b);
    copy(take("ffn.mix", {d_.n_ffn_mix(), 1, C}), y.ffn_mix);
    linear(take("ffn.key.weight", {d_.F, C}), y.ffn_key);
    linear(take("ffn.value.weight", {C, d_.F}), y.ffn_value);
    if (d_.version != 7) linear(take("ffn.receptance.weight", {C, C}), y.ffn_rec);
  }

  at::Tensor take(const char* name, std::vector<int64_t> shape) {
    TORCH_CHECK_VALUE(next_ < params_.size(), "rwkv_pack: too few parameters (", params_.size(), ") for ", name);
    const at::Tensor& t = params_[next_];
    TORCH_CHECK_VALUE(t.sizes() == c10::IntArrayRef(shape), "rwkv_pack: parameter ", next_, " (", name, ") must be ",
                      c10::IntArrayRef(shape), ", got ", t.sizes());
    ++next_;
    return t.contiguous();
  }
  void copy(const at::Tensor& t, int64_t offset) {
    const T* src = t.data_ptr<T>();
    std::copy(src, src + t.numel(), dst_ + offset);
  }
  // A matrix whose element (k, n) is src[k * sk + n * sn].
  void pack(const T* src, int64_t sk, int64_t sn, const Mat& m) {
    const int64_t lanes = lanes_of<T>(), block = kBlockVectors * lanes;
    for (int64_t c0 = 0; c0 < m.N; c0 += block) {
      const int64_t w = std::min(block, m.N - c0), wp = round_up(w, lanes);
      T* base = dst_ + m.offset + m.K * c0;
      for (int64_t k = 0; k < m.K; ++k)
        for (int64_t j = 0; j < wp; ++j) base[k * wp + j] = j < w ? src[k * sk + (c0 + j) * sn] : T(0);
    }
  }
  void linear(const at::Tensor& weight, const Mat& m) { pack(weight.data_ptr<T>(), 1, m.K, m); }  // (out, in)
  void plain(const at::Tensor& weight, const Mat& m) { pack(weight.data_ptr<T>(), m.N, 1, m); }   // (in, out)
  void stacked(const at::Tensor& weight, const Mat* mats, int n) {                                 // (n, in, out)
    for (int i = 0; i < n; ++i) pack(weight.data_ptr<T>() + i * mats[i].K * mats[i].N, mats[i].N, 1, mats[i]);
  }

  at::TensorList params_;
  const Dims& d_;
  const Layout& l_;
  T* dst_;
  size_t next_ = 0;
};

}  // namespace

int64_t version_of(const at::Tensor& t) { return static_cast<int64_t>(t._version()); }
int64_t pointer_of(const at::Tensor& t) { return reinterpret_cast<int64_t>(t.data_ptr()); }

void check_params(const char* op, at::TensorList params, at::ScalarType dtype) {
  for (size_t i = 0; i < params.size(); ++i) {
    const at::Tensor& p = params[i];
    TORCH_CHECK_VALUE(p.defined() && p.device().is_cpu(), op, ": parameter ", i, " must be a CPU tensor");
    TORCH_CHECK_TYPE(p.scalar_type() == dtype, op, ": parameter ", i, " has dtype ", p.scalar_type(),
                     " but the packed weights are ", dtype, " (pack again after changing the model's dtype)");
  }
}

template <typename T>
void pack_into(at::TensorList params, const Dims& d, uint8_t* base) {
  const Layout l = make_layout(d, lanes_of<T>());
  int64_t* header = reinterpret_cast<int64_t*>(base);
  T* data = reinterpret_cast<T*>(base + data_offset_bytes(params.size()));
  Packer<T>(params, d, l, data).run();
  int64_t* signature = header + kFixedWords;
  for (size_t i = 0; i < params.size(); ++i) {
    signature[2 * i] = version_of(params[i]);
    signature[2 * i + 1] = pointer_of(params[i]);
  }
}

template void pack_into<float>(at::TensorList, const Dims&, uint8_t*);
template void pack_into<double>(at::TensorList, const Dims&, uint8_t*);

}  // namespace fused_step

using namespace fused_step;

at::Tensor rwkv_pack(at::TensorList params, c10::IntArrayRef dims_in, c10::ArrayRef<double> scalars) {
  const Dims d = dims_from(dims_in);
  TORCH_CHECK_VALUE(!params.empty(), "rwkv_pack: no parameters");
  const at::ScalarType dtype = params[0].scalar_type();
  TORCH_CHECK_TYPE(dtype == at::kFloat || dtype == at::kDouble, "rwkv_pack: parameters must be float32 or float64, got ",
                   dtype);
  check_params("rwkv_pack", params, dtype);
  TORCH_CHECK_VALUE(static_cast<int64_t>(scalars.size()) == d.n_scalars(), "rwkv_pack: scalars must hold ",
                    d.n_scalars(), " values (max_action, 2 + 3 per layer LayerNorm/GroupNorm eps), got ", scalars.size());
  at::Tensor packed;
  AT_DISPATCH_FLOATING_TYPES(dtype, "rwkv_pack", [&] {
    const Layout l = make_layout(d, lanes_of<scalar_t>());
    const int64_t offset = data_offset_bytes(params.size());
    packed = at::zeros({offset + l.size * int64_t(sizeof(scalar_t))}, at::TensorOptions().dtype(at::kByte));
    uint8_t* base = packed.data_ptr<uint8_t>();
    int64_t* header = reinterpret_cast<int64_t*>(base);
    header[0] = kMagic;
    header[1] = dtype == at::kFloat ? 0 : 1;
    for (int i = 0; i < kNumDims; ++i) header[2 + i] = dims_in[i];
    header[2 + kNumDims] = params.size();
    scalar_t* data = reinterpret_cast<scalar_t*>(base + offset);
    for (size_t i = 0; i < scalars.size(); ++i) data[l.scalars + i] = static_cast<scalar_t>(scalars[i]);
    pack_into<scalar_t>(params, d, base);
  });
  return packed;
}

}  // namespace drwkv
