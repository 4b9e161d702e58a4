"""One SAC or ProtoSAC gradient step in plain PyTorch: the independent reference that
inspector-core/tests/integration/reference_update.rs holds our updates to.

usage: reference_update.py MANIFEST_JSON

MANIFEST_JSON: {"cases": [case, ...]}, each case
  {"algo": "sac" | "protosac",
   "state": "in.safetensors",    # parameters θ₀ under the checkpoint's names (docs/checkpoint-format.md)
   "batch": "batch.safetensors", # obs, actions, rewards [B,1], next_obs, dones [B,1],
                                 # noise_pi, noise_next [B,A]: the N(0,1) draws of a ~ π(s), a' ~ π(s')
   "out": "out.safetensors",     # written: the updated parameters, Adam moments, and losses as JSON beside
   "hp": {"learning_rate", "gamma", "tau", "target_update_interval", "n_updates" (before this step),
          "ent_coef": {"mode": "auto", "init": x} | {"mode": "fixed", "value": x},
          "target_entropy": null | x},
   "proto": {"warmup_updates", "tau_in_warmup", "reg_gamma", "orth_loss", "ent_loss", "sim_eps"},
   "adam": {group: {"exp_avg_sq": v0, "step": k}}}  # every parameter's Adam state before the step
                                                    # (exp_avg 0, exp_avg_sq v0), per optimiser group

Written from the paper (eq. 4-6, 8, 10, 11, 13-16) and Stable-Baselines3 2.9's SAC.train(), not
from the Rust code: a squashed Gaussian with torch.distributions.Normal, one torch.optim.Adam per
optimiser, SB3's order (α loss and step with α read first; the target without gradients; the
critic step; the actor loss through the updated critics; Polyak). Computed in float64.

Where the project fixes what SB3 and the paper leave open, this follows the project's documented
choice (inspector-core/src/train/protosac/, docs/protosac.md):
- targets are Polyak-averaged after update number k (k = n_updates + 1) when k is a multiple of
  target_update_interval (SB3 counts the gradient step within one train() call instead);
- ProtoSAC: z = f_s(s) with LayerNorm (no affine) + tanh after the last layer; the actor reads z
  detached, so f_s learns from the critic loss only; the critic is Q_i([z, relu(f_a(a))]); the
  Bellman target takes a' from the actor on the online z' and Q̄ on the target encoder's z';
  τ = softplus(τ̃) and σ_i = exp(clamp(log σ̃_i, -20, 2)) are the trained parameterisation;
  for the first `warmup_updates` updates the critic learns and, with tau_in_warmup, τ̃ alone
  takes a step on the whole loss (eq. 16); the rest of the actor waits.
"""
import json
import math
import struct
import sys

import torch
import torch.nn.functional as F
from torch.distributions import Normal

DT = torch.float64
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
TANH_EPS = 1e-6  # SB3's squashed Gaussian
LAYERNORM_EPS = 1e-5


def read_safetensors(path):
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + n])
    header.pop("__metadata__", None)
    data = raw[8 + n :]
    dtypes = {"F32": torch.float32, "F64": torch.float64}
    out = {}
    for name, v in header.items():
        lo, hi = v["data_offsets"]
        t = torch.frombuffer(bytearray(data[lo:hi]), dtype=dtypes[v["dtype"]]) if hi > lo else torch.zeros(0)
        out[name] = t.reshape(v["shape"]).to(DT)
    return out


def write_safetensors(path, tensors):
    header, blobs, offset = {}, [], 0
    for name, t in sorted(tensors.items()):
        b = t.detach().to(torch.float64).contiguous().numpy().tobytes()
        header[name] = {"dtype": "F64", "shape": list(t.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def layers(t, prefix):
    """[(W, b)] of `{prefix}.{k}.weight` in k order (k = 0, 1, … or 0, 2, …)."""
    ks = sorted(int(n[len(prefix) + 1 :].split(".")[0]) for n in t if n.startswith(prefix + ".") and n.endswith(".weight"))
    return [(t[f"{prefix}.{k}.weight"], t[f"{prefix}.{k}.bias"]) for k in ks]


def mlp(x, ls, relu_last):
    for k, (w, b) in enumerate(ls):
        x = F.linear(x, w, b)
        if k + 1 < len(ls) or relu_last:
            x = F.relu(x)
    return x


def n_critics(t, prefix):
    return len({n.split(".")[1] for n in t if n.startswith(prefix + ".qf")})


def squashed_sample(mean, std, noise):
    """a = tanh(u), u = mean + std·ξ (rsample), log π(a) = Σ log N(u) − Σ log(1 − a² + ε) [B]."""
    u = mean + std * noise
    a = torch.tanh(u)
    log_prob = Normal(mean, std).log_prob(u).sum(-1) - torch.log(1 - a.pow(2) + TANH_EPS).sum(-1)
    return a, log_prob


def adam(params, lr):
    """torch.optim.Adam over [(param, init)] with each parameter's state set to exp_avg 0,
    exp_avg_sq init["exp_avg_sq"] and step init["step"] (as if it had stepped that often)."""
    opt = torch.optim.Adam([p for p, _ in params], lr=lr, foreach=False)
    for p, init in params:
        opt.state[p] = {
            "step": torch.tensor(float(init["step"])),
            "exp_avg": torch.zeros_like(p),
            "exp_avg_sq": torch.full_like(p, float(init["exp_avg_sq"])),
        }
    return opt


def moments(opt, params, group):
    """The group's moments concatenated in this script's order (the test compares them as sets)."""
    out = {}
    for key in ["exp_avg", "exp_avg_sq"]:
        out[f"optimizer.{group}.{key}"] = torch.cat([opt.state[p][key].flatten() for p in params])
    out[f"optimizer.{group}.step"] = opt.state[params[0]]["step"].reshape(1).to(DT)
    return out


class EntCoef:
    """SB3's ent_coef: fixed, or log α learned by L_α = −mean(log α · (log π + H̄)) with its own Adam."""

    def __init__(self, t, hp, act_dim):
        cfg = hp["ent_coef"]
        self.fixed = cfg["mode"] == "fixed"
        if self.fixed:
            self.value = float(cfg["value"])
            return
        self.log_alpha = t["log_ent_coef"].clone().requires_grad_(True)
        self.opt = torch.optim.Adam([self.log_alpha], lr=hp["learning_rate"], foreach=False)
        te = hp.get("target_entropy")
        self.target = -float(act_dim) if te is None else float(te)

    def step(self, log_prob):
        """α read before its update, then one step; returns (α, L_α)."""
        if self.fixed:
            return self.value, 0.0
        alpha = math.exp(self.log_alpha.item())
        loss = -(self.log_alpha * (log_prob + self.target).detach()).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return alpha, loss.item()


def polyak_update(pairs, tau):
    """SB3 polyak_update: θ' ← (1 − τ) θ' + τ θ."""
    with torch.no_grad():
        for p, tp in pairs:
            tp.mul_(1 - tau).add_(p, alpha=tau)


def polyak_due(hp):
    return (hp["n_updates"] + 1) % hp["target_update_interval"] == 0


def sac_step(t, batch, hp, init):
    obs, act, rew, nobs, done = (batch[k] for k in ["obs", "actions", "rewards", "next_obs", "dones"])
    act_dim = act.shape[1]
    actor_names = [n for n in t if n.startswith("actor.")]
    critic_names = [n for n in t if n.startswith("critic.")]
    for n in actor_names + critic_names:
        t[n].requires_grad_(True)
    target_names = [n for n in t if n.startswith("critic_target.")]

    def actor(o, noise):
        h = mlp(o, layers(t, "actor.latent_pi"), relu_last=True)
        mean = F.linear(h, t["actor.mu.weight"], t["actor.mu.bias"])
        log_std = F.linear(h, t["actor.log_std.weight"], t["actor.log_std.bias"]).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return squashed_sample(mean, log_std.exp(), noise)

    def q_values(prefix, o, a):
        x = torch.cat([o, a], 1)
        return [mlp(x, layers(t, f"{prefix}.qf{i}"), relu_last=False) for i in range(n_critics(t, prefix))]

    actor_opt = adam([(t[n], init["actor"]) for n in actor_names], hp["learning_rate"])
    critic_opt = adam([(t[n], init["critic"]) for n in critic_names], hp["learning_rate"])
    ent = EntCoef(t, hp, act_dim)

    actions_pi, log_prob = actor(obs, batch["noise_pi"])
    log_prob = log_prob.reshape(-1, 1)
    alpha, ent_coef_loss = ent.step(log_prob)
    with torch.no_grad():
        next_a, next_log_prob = actor(nobs, batch["noise_next"])
        next_q = torch.cat(q_values("critic_target", nobs, next_a), 1).min(1, keepdim=True).values
        next_q = next_q - alpha * next_log_prob.reshape(-1, 1)
        y = rew + (1 - done) * hp["gamma"] * next_q  # eq. 4
    critic_loss = 0.5 * sum(F.mse_loss(q, y) for q in q_values("critic", obs, act))  # eq. 5
    critic_opt.zero_grad()
    critic_loss.backward()
    critic_opt.step()
    min_q_pi = torch.cat(q_values("critic", obs, actions_pi), 1).min(1, keepdim=True).values
    actor_loss = (alpha * log_prob - min_q_pi).mean()  # eq. 6
    actor_opt.zero_grad()
    actor_loss.backward()
    actor_opt.step()
    if polyak_due(hp):
        polyak_update([(t["critic." + n[len("critic_target.") :]], t[n]) for n in target_names], hp["tau"])

    out = {n: t[n] for n in actor_names + critic_names + target_names}
    if not ent.fixed:
        out["log_ent_coef"] = ent.log_alpha
    out.update(moments(actor_opt, [t[n] for n in actor_names], "actor"))
    out.update(moments(critic_opt, [t[n] for n in critic_names], "critic"))
    stats = {
        "critic_loss": critic_loss.item(),
        "actor_loss": actor_loss.item(),
        "ent_coef": alpha,
        "ent_coef_loss": ent_coef_loss,
        "entropy": -log_prob.mean().item(),
    }
    return out, stats


def protosac_step(t, batch, hp, php, init):
    obs, act, rew, nobs, done = (batch[k] for k in ["obs", "actions", "rewards", "next_obs", "dones"])
    act_dim = act.shape[1]
    # f_s and the critic train together (one optimiser); the actor is p, τ̃, μ, log σ̃.
    critic_names = [n for n in t if n.startswith("encoder.") or n.startswith("critic.")]
    actor_names = ["actor.prototypes", "actor.mu", "actor.log_sigma"]
    tau_name = "actor.tau_raw"
    for n in critic_names + actor_names + [tau_name]:
        t[n].requires_grad_(True)
    target_names = [n for n in t if n.startswith("critic_target.")]

    def encode(prefix, o):
        h = mlp(o, layers(t, prefix), relu_last=False)
        return torch.tanh(F.layer_norm(h, h.shape[-1:], eps=LAYERNORM_EPS))

    def proto_actor(z):
        p = t["actor.prototypes"]
        d = (z[:, None, :] - p[None, :, :]).pow(2).sum(-1).sqrt()
        sim = torch.log((d + 1) / (d + php["sim_eps"]))  # eq. 8
        weights = torch.softmax(F.softplus(t[tau_name]) * sim, -1)  # eq. 10
        sigma = t["actor.log_sigma"].clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
        return weights, weights @ t["actor.mu"], weights @ sigma  # eq. 11

    def q_values(prefix, enc_prefix, z, a):
        za = F.relu(F.linear(a, t[f"{enc_prefix}.0.weight"], t[f"{enc_prefix}.0.bias"]))
        x = torch.cat([z, za], 1)
        return torch.cat([mlp(x, layers(t, f"{prefix}.qf{i}"), relu_last=False) for i in range(n_critics(t, prefix))], 1)

    critic_opt = adam([(t[n], init["critic"]) for n in critic_names], hp["learning_rate"])
    # One actor optimiser; torch keeps Adam's state per parameter, so τ̃ (which also steps in
    # the warm-up) can have stepped more often than p, μ and log σ̃.
    actor_opt = adam([(t[n], init["actor"]) for n in actor_names] + [(t[tau_name], init["tau"])], hp["learning_rate"])
    ent = EntCoef(t, hp, act_dim)

    z = encode("encoder", obs)
    weights, mean, std = proto_actor(z.detach())
    actions_pi, log_prob = squashed_sample(mean, std, batch["noise_pi"])
    log_prob = log_prob.reshape(-1, 1)
    alpha, ent_coef_loss = ent.step(log_prob)
    with torch.no_grad():
        nz = encode("encoder", nobs)
        _, nmean, nstd = proto_actor(nz)
        next_a, next_log_prob = squashed_sample(nmean, nstd, batch["noise_next"])
        nzt = encode("critic_target.encoder", nobs)
        next_q = q_values("critic_target", "critic_target.action_encoder", nzt, next_a).min(1, keepdim=True).values
        y = rew + (1 - done) * hp["gamma"] * (next_q - alpha * next_log_prob.reshape(-1, 1))  # eq. 4
    q = q_values("critic", "critic.action_encoder", z, act)
    critic_loss = 0.5 * sum(F.mse_loss(q[:, i : i + 1], y) for i in range(q.shape[1]))  # eq. 5
    critic_opt.zero_grad()
    critic_loss.backward()
    critic_opt.step()

    stats = {"critic_loss": critic_loss.item(), "ent_coef": alpha, "ent_coef_loss": ent_coef_loss,
             "entropy": -log_prob.mean().item(), "actor_loss": 0.0,
             "tau_loss": None, "orth_loss": None, "ent_loss": None}
    actor_phase = hp["n_updates"] >= php["warmup_updates"]
    if actor_phase or php["tau_in_warmup"]:
        min_q_pi = q_values("critic", "critic.action_encoder", encode("encoder", obs), actions_pi).min(1, keepdim=True).values
        policy_loss = (alpha * log_prob - min_q_pi).mean()  # eq. 6
        ent_loss = (weights * torch.log(weights)).sum(-1).mean()  # eq. 15
        p = t["actor.prototypes"]
        orth_loss = torch.linalg.matrix_norm(p @ p.T - torch.eye(p.shape[0], dtype=DT), "fro")  # eq. 14
        tau_loss = F.softplus(t[tau_name]).sum()  # eq. 13
        loss = policy_loss + php["reg_gamma"] * tau_loss  # eq. 16, with the ablation switches
        if php["ent_loss"]:
            loss = loss + alpha * ent_loss
        if php["orth_loss"]:
            loss = loss + php["reg_gamma"] * orth_loss
        actor_opt.zero_grad()
        loss.backward()
        if not actor_phase:
            for n in actor_names:  # the warm-up: τ alone steps (Adam skips parameters without grad)
                t[n].grad = None
        actor_opt.step()
        stats.update(actor_loss=policy_loss.item(), tau_loss=tau_loss.item(),
                     orth_loss=orth_loss.item(), ent_loss=ent_loss.item())
    if polyak_due(hp):
        pairs = []
        for n in target_names:
            rest = n[len("critic_target.") :]
            online = rest if rest.startswith("encoder.") else "critic." + rest
            pairs.append((t[online], t[n]))
        polyak_update(pairs, hp["tau"])

    out = {n: t[n] for n in critic_names + actor_names + [tau_name] + target_names}
    if not ent.fixed:
        out["log_ent_coef"] = ent.log_alpha
    out.update(moments(actor_opt, [t[n] for n in actor_names], "actor"))
    out.update(moments(actor_opt, [t[tau_name]], "tau"))
    out.update(moments(critic_opt, [t[n] for n in critic_names], "critic"))
    return out, stats


def main():
    torch.set_default_dtype(DT)
    manifest = json.load(open(sys.argv[1]))
    for case in manifest["cases"]:
        t = read_safetensors(case["state"])
        batch = read_safetensors(case["batch"])
        if case["algo"] == "sac":
            out, stats = sac_step(t, batch, case["hp"], case["adam"])
        elif case["algo"] == "protosac":
            out, stats = protosac_step(t, batch, case["hp"], case["proto"], case["adam"])
        else:
            sys.exit(f"unknown algo {case['algo']!r}")
        write_safetensors(case["out"], out)
        json.dump(stats, open(case["out"] + ".json", "w"))


if __name__ == "__main__":
    main()
