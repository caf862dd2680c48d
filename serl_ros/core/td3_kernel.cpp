// The TD3 update (core/td3.py, ``TD3.update``) as one C++ call: the same ATen operations, with the same
// arguments, in the same order as the Python of ``critic_gradients``, ``actor_gradients``, core/adam.py's fused
// Adam and the soft update, so the result is the same to the bit (test_td3_kernel.py checks it). What it
// saves is what lies around the operations: the Python call of each of the ~350 (about 1 us apiece), and the
// page faults of fresh buffers (the large intermediates, (B, 256) and (2, B, 256) floats, are written into a
// ``Workspace`` that the agent keeps, so the allocator does not map and unmap them on every update).
// Built on first use by core/kernel.py (scripts/setup.sh builds it ahead); never imports Python objects other
// than tensors, and runs without the GIL.
#include <torch/extension.h>
#include <vector>
using at::Tensor;
using TL = std::vector<Tensor>;

// What each workspace buffer holds, per layer: the target actor's and the target critics' layer outputs, the
// critics' outputs, their input gradients and weight gradients, the actor's and Q1's outputs, Q1's input
// gradients, the actor's weight gradients and input gradients.
enum Kind { ATH, TQH, QH, GC, GW, AH, QA, GA, GAW, GAX, N_KINDS };
constexpr size_t MAX_LAYERS = 64;

struct Workspace {
  std::vector<Tensor> bufs = std::vector<Tensor>(N_KINDS * MAX_LAYERS);
  // kind k of layer i, (re)made when its shape, dtype or device changed
  Tensor& get(Kind k, size_t i, at::IntArrayRef sizes, const Tensor& like) {
    TORCH_CHECK(i < MAX_LAYERS, "TD3 kernel: networks of more than ", MAX_LAYERS, " layers are not supported");
    Tensor& t = bufs[k * MAX_LAYERS + i];
    if (!t.defined() || t.sizes() != sizes || t.dtype() != like.dtype() || t.device() != like.device())
      t = at::empty(sizes, like.options());
    return t;
  }
};

// Adam's step counters += 1, what core/adam.py's `torch._foreach_add_(steps, 1)` does to the float32
// counters, without its per-tensor scalar conversions (about 20 us a step; the same float addition).
static void count_step(const TL& steps) {
  for (const Tensor& s : steps) {
    if (s.device().is_cpu() && s.scalar_type() == at::kFloat && s.numel() == 1 && s.is_contiguous())
      *s.data_ptr<float>() += 1.0f;
    else
      s.add_(1);
  }
}

std::vector<Tensor> td3_update(Workspace& ws, Tensor obs, Tensor act, Tensor rew, Tensor next_obs, Tensor done, Tensor noise,
    TL A, TL At, TL W, TL b, TL TW, TL Tb,
    TL cm, TL cv, TL cs, TL am, TL av, TL as_, TL src, TL tgt,
    double gamma, double max_action, double tau, bool policy_step,
    std::vector<double> copt, std::vector<double> aopt) {
  at::NoGradGuard ng;
  const int64_t n = obs.size(0);
  const size_t L = W.size(), nA = A.size() / 2;
  auto lin_view = [](const Tensor& w) {  // a single-output stacked weight as (E, 1, d_in) memory, transposed
    return w.size(-1) == 1 ? w.view({w.size(0), 1, w.size(1)}).transpose(1, 2) : w;
  };
  // ---- target actor
  Tensor x = next_obs;
  for (size_t i = 0; i < nA; ++i) {
    const Tensor& w = At[2 * i];
    Tensor& o = ws.get(ATH, i, {n, w.size(0)}, obs);
    x = at::addmm_out(o, At[2 * i + 1], x, w.t());
    if (i + 1 < nA) x.relu_();
  }
  Tensor next_act = at::tanh(x).mul_(max_action).add_(noise).clamp_(-max_action, max_action);
  Tensor san = at::cat({next_obs, next_act}, 1);
  x = san.expand({2, san.size(0), san.size(1)});
  for (size_t i = 0; i < L; ++i) {
    Tensor wv = lin_view(TW[i]);
    Tensor& o = ws.get(TQH, i, {2, n, wv.size(2)}, obs);
    x = at::baddbmm_out(o, Tb[i], x, wv);
    if (i + 1 < L) x.relu_();
  }
  Tensor tq = x;
  Tensor ndg = at::rsub(done, 1.0).mul_(gamma);
  Tensor y = at::addcmul(rew, ndg, at::minimum(tq[0], tq[1]).squeeze(1)).unsqueeze(1);
  // ---- critic forward, keeping each layer's input
  Tensor sa = at::cat({obs, act}, 1);
  TL acts{sa.expand({2, sa.size(0), sa.size(1)})};
  x = acts[0];
  for (size_t i = 0; i < L; ++i) {
    Tensor wv = lin_view(W[i]);
    Tensor& o = ws.get(QH, i, {2, n, wv.size(2)}, obs);
    x = at::baddbmm_out(o, b[i], x, wv);
    if (i + 1 < L) { x.relu_(); acts.push_back(x); }
  }
  Tensor d = x - y;
  Tensor closs = d.pow(2).sum().div(n);
  Tensor g = d.mul_(2.0 / n);
  TL grads(2 * L);
  for (int64_t i = (int64_t)L - 1; i >= 0; --i) {
    Tensor dx;
    if (W[i].size(-1) == 1) {
      grads[i] = at::bmm(g.transpose(1, 2), acts[i]).view(W[i].sizes());
      Tensor& o = ws.get(GC, i, {2, n, W[i].size(1)}, obs);
      dx = at::mul_out(o, g, W[i].transpose(1, 2));
    } else {
      Tensor& gw = ws.get(GW, i, W[i].sizes(), obs);
      grads[i] = at::bmm_out(gw, acts[i].transpose(1, 2), g);
      if (i > 0) {
        Tensor& o = ws.get(GC, i, {2, n, W[i].size(1)}, obs);
        dx = at::bmm_out(o, g, W[i].transpose(1, 2));
      }
    }
    grads[L + i] = g.sum(1, true);
    if (i > 0) g = at::threshold_backward_out(dx, dx, acts[i], 0.0);
  }
  TL cparams(W);
  cparams.insert(cparams.end(), b.begin(), b.end());
  count_step(cs);
  at::_fused_adam_(cparams, grads, cm, cv, {}, cs, copt[0], copt[1], copt[2], 0.0, copt[3], false, false, std::nullopt, std::nullopt);
  if (!policy_step) return {closs};
  // ---- actor
  TL aacts{obs};
  x = obs;
  for (size_t i = 0; i < nA; ++i) {
    const Tensor& w = A[2 * i];
    Tensor& o = ws.get(AH, i, {n, w.size(0)}, obs);
    x = at::addmm_out(o, A[2 * i + 1], x, w.t());
    if (i + 1 < nA) { x.relu_(); aacts.push_back(x); }
  }
  Tensor th = at::tanh(x);
  Tensor saa = at::cat({obs, th * max_action}, 1);
  const int64_t skip = obs.size(1);
  const double dq = -1.0 / n;
  TL qa;
  x = saa;
  for (size_t i = 0; i < L; ++i) {
    Tensor& o = ws.get(QA, i, {n, W[i].size(2)}, obs);
    x = at::addmm_out(o, b[i][0], x, W[i][0]);
    if (i + 1 < L) { x.relu_(); qa.push_back(x); }
  }
  Tensor ga;
  if (L == 1) {
    ga = (W[0][0].slice(0, skip).t() * dq).repeat({x.size(0), 1});
  } else {
    Tensor gl = (W[L - 1][0].t() * dq).expand({x.size(0), -1});
    Tensor& o = ws.get(GA, L - 1, qa[L - 2].sizes(), obs);
    ga = at::threshold_backward_out(o, gl, qa[L - 2], 0.0);
    for (int64_t i = (int64_t)L - 2; i >= 0; --i) {
      Tensor wt = (i ? W[i][0] : W[0][0].slice(0, skip)).t();
      Tensor& o2 = ws.get(GA, i, {n, wt.size(1)}, obs);
      ga = at::mm_out(o2, ga, wt);
      if (i > 0) ga = at::threshold_backward_out(ga, ga, qa[i - 1], 0.0);
    }
  }
  Tensor aloss = x.mean().neg();
  ga = ga.mul_(at::rsub(th * th, 1.0)).mul_(max_action);
  TL agr(2 * nA);
  for (int64_t i = (int64_t)nA - 1; i >= 0; --i) {
    const Tensor& w = A[2 * i];
    if (i == 0) {
      agr[0] = aacts[0].t().mm(ga).t().contiguous();
    } else {
      Tensor& gw = ws.get(GAW, i, w.sizes(), obs);
      agr[2 * i] = at::mm_out(gw, ga.t(), aacts[i]);
    }
    agr[2 * i + 1] = ga.sum(0);
    if (i > 0) {
      Tensor& o = ws.get(GAX, i, {n, w.size(1)}, obs);
      ga = at::mm_out(o, ga, w);
      ga = at::threshold_backward_out(ga, ga, aacts[i], 0.0);
    }
  }
  count_step(as_);
  at::_fused_adam_(A, agr, am, av, {}, as_, aopt[0], aopt[1], aopt[2], 0.0, aopt[3], false, false, std::nullopt, std::nullopt);
  at::_foreach_lerp_(tgt, src, tau);
  return {closs, aloss};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  // a copied agent (copy.deepcopy) gets a workspace of its own, empty
  py::class_<Workspace>(m, "Workspace").def(py::init<>()).def("__deepcopy__", [](const Workspace&, py::dict) { return Workspace(); });
  m.def("td3_update", &td3_update, py::call_guard<py::gil_scoped_release>());
}
