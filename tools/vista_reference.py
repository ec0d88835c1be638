#!/usr/bin/env python3
"""PyTorch reference of the VISTA model (written from the vista-rs spec, not from the authors' code),
and the numeric fixtures the Rust port is checked against.

Usage (from the repository root):
    python tools/vista_reference.py
        regenerates tests/fixtures/vista/tiny/{model.safetensors,config.json,io.safetensors}
    python tools/vista_reference.py check-export <model.safetensors> <io.safetensors> [<config.json>]
        loads an exported state dict (e.g. written by the Rust side) into this reference model, runs
        the inputs stored in <io.safetensors> and prints the max abs diff to every stored output.
        The config defaults to config.json beside the model file, else beside the io file.
    python tools/vista_reference.py bench [iters]
        times the paper-size model (ViT-S/16 at 192x192, decoder 6 x 512) as `cargo bench --bench
        model` does: inference at batch 5 (no_grad) and one AdamW training step at batch 2
        (encoder at 0.1x lr, global-norm clipping 1.0), eager fp32 with threads = cores; prints one
        JSON line {"infer_b5_s", "train_b2_s", ...} of medians (benches/common.rs reads it).

Deterministic (fixed seeds, CPU, float32, eager attention). Generated with torch 2.15.0,
transformers 5.27.1, numpy 2.4.6 (the versions used are written into io.safetensors' metadata).

Model (sizes: tiny fixture / full VISTA):
  encoder      HF DINOv3ViTModel; patch tokens last_hidden_state[:, 1+R:] -> [N, C, h, w]
  projector    conv_in 1x1 C->d, GELU(erf), conv_mid 1x1 d->d, pixel_unshuffle(2), conv_out 1x1 4d->d,
               flattened row-major over the (h/2, w/2) grid -> [N, T, d]
  action_history  fc1 4->a_hidden, ReLU, fc2 a_hidden->d, ReLU
  decoder      temporal_embedding (k+1, d); pre-norm layers (norm1, attention.{q,k,v,o}_proj,
               norm2, mlp.fc1/fc2), no final norm; 2D RoPE (theta 100) on q/k of image tokens only
  readout      Embedding(2, d): row 0 distance token, row 1 action token
  heads        distance_head fc1/fc2 (-> 1), action_head fc1/fc2 (-> l*4); xy cumsum, (cos,sin) normalized
Sequence: [frame 0 .. frame k-1 tokens, goal tokens, hist_0 .. hist_{k-2}, dist readout, action readout].

State-dict names: the encoder's keys use the HF *file* names (`encoder.layer.N.…`); in memory
transformers nests the layers as `encoder.model.layer.N.…` - see vista_state_dict().
"""

import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F
import transformers
from torch import nn
from transformers import DINOv3ViTConfig, DINOv3ViTModel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dinov3_fixtures import TINY_KW, VITS16_KW, perturb_dinov3_  # noqa: E402
from fixture_io import write_safetensors  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "fixtures", "vista", "tiny")

TINY_CFG = {
    "image_size": [64, 64],  # [H, W]
    "d_model": 64,
    "num_heads": 4,
    "num_layers": 2,
    "ff_mult": 4,
    "action_hidden": 32,
    "head_hidden": 32,
    "context_size": 5,  # k observation frames (oldest first); k+1 images with the goal
    "len_traj_pred": 5,  # l predicted waypoints
    "rope_theta": 100.0,
    "layer_norm_eps": 1e-5,
    "use_action_history": True,
    "loss_lambda": 0.5,
    "loss_mu": 0.01,
}

GRAD_PARAMS = [
    "encoder.embeddings.patch_embeddings.weight",
    "encoder.layer.0.attention.q_proj.weight",
    "encoder.layer.1.layer_scale2.lambda1",
    "encoder.embeddings.register_tokens",
    "projector.conv_out.weight",
    "action_history.fc1.weight",
    "decoder.temporal_embedding.weight",
    "decoder.layers.0.attention.k_proj.weight",
    "decoder.layers.1.mlp.fc2.bias",
    "readout.weight",
    "distance_head.fc2.weight",
    "action_head.fc2.weight",
]


# ------------------------------------------------------------------------------- model
def rope1d(t, pos, theta):
    """1-D RoPE on the last dim (size Dh) of t [..., S, Dh] at integer positions pos [S]."""
    dh = t.shape[-1]
    inv_freq = 1.0 / (theta ** (torch.arange(0, dh, 2, dtype=torch.float32) / dh))
    freqs = pos.to(torch.float32)[:, None] * inv_freq[None, :]
    emb = torch.cat((freqs, freqs), dim=-1)
    cos, sin = emb.cos(), emb.sin()
    rot = torch.cat((-t[..., dh // 2:], t[..., : dh // 2]), dim=-1)
    return t * cos + rot * sin


def rope2d(t, rows, cols, theta):
    """CroCo RoPE2D: first half of the head dim rotated by row, second half by column."""
    d = t.shape[-1]
    y, x = t[..., : d // 2], t[..., d // 2:]
    return torch.cat((rope1d(y, rows, theta), rope1d(x, cols, theta)), dim=-1)


class Projector(nn.Module):
    def __init__(self, c_enc, d):
        super().__init__()
        self.conv_in = nn.Conv2d(c_enc, d, 1)
        self.conv_mid = nn.Conv2d(d, d, 1)
        self.conv_out = nn.Conv2d(4 * d, d, 1)

    def forward(self, x):  # [N, C, h, w] -> [N, (h/2)(w/2), d]
        x = self.conv_mid(F.gelu(self.conv_in(x)))
        x = self.conv_out(F.pixel_unshuffle(x, 2))
        return x.flatten(2).transpose(1, 2)


class TwoLayer(nn.Module):
    def __init__(self, i, h, o, final_relu):
        super().__init__()
        self.fc1 = nn.Linear(i, h)
        self.fc2 = nn.Linear(h, o)
        self.final_relu = final_relu

    def forward(self, x):
        x = self.fc2(F.relu(self.fc1(x)))
        return F.relu(x) if self.final_relu else x


class Attention(nn.Module):
    def __init__(self, d, nh, p=0.0):
        super().__init__()
        self.nh = nh
        self.p = p  # dropout on the attention weights (train mode only)
        self.q_proj = nn.Linear(d, d)
        self.k_proj = nn.Linear(d, d)
        self.v_proj = nn.Linear(d, d)
        self.o_proj = nn.Linear(d, d)

    def forward(self, x, n_img, rows, cols, theta):
        b, s, d = x.shape
        hd = d // self.nh
        q, k, v = (p(x).view(b, s, self.nh, hd).transpose(1, 2) for p in (self.q_proj, self.k_proj, self.v_proj))
        q = torch.cat((rope2d(q[:, :, :n_img], rows, cols, theta), q[:, :, n_img:]), dim=2)
        k = torch.cat((rope2d(k[:, :, :n_img], rows, cols, theta), k[:, :, n_img:]), dim=2)
        a = torch.softmax(torch.matmul(q, k.transpose(-1, -2)) * hd ** -0.5, dim=-1)
        a = F.dropout(a, self.p, self.training)
        o = torch.matmul(a, v).transpose(1, 2).reshape(b, s, d)
        return self.o_proj(o)


class Mlp(nn.Module):
    def __init__(self, d, ff, p=0.0):
        super().__init__()
        self.fc1 = nn.Linear(d, ff)
        self.fc2 = nn.Linear(ff, d)
        self.p = p

    def forward(self, x):
        return self.fc2(F.dropout(F.gelu(self.fc1(x)), self.p, self.training))


class DecoderLayer(nn.Module):
    """Dropout p (0 in the fixtures; the Rust default 0.1 in `bench`) where the Rust decoder has
    it: on the attention weights, after attention, inside and after the feed-forward."""

    def __init__(self, d, nh, ff, eps, p=0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, eps=eps)
        self.attention = Attention(d, nh, p)
        self.norm2 = nn.LayerNorm(d, eps=eps)
        self.mlp = Mlp(d, ff, p)
        self.p = p

    def forward(self, x, n_img, rows, cols, theta):
        x = x + F.dropout(self.attention(self.norm1(x), n_img, rows, cols, theta), self.p, self.training)
        return x + F.dropout(self.mlp(self.norm2(x)), self.p, self.training)


class Decoder(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg["d_model"]
        self.temporal_embedding = nn.Embedding(cfg["context_size"] + 1, d)
        self.layers = nn.ModuleList(
            DecoderLayer(d, cfg["num_heads"], cfg["ff_mult"] * d, cfg["layer_norm_eps"], cfg.get("dropout", 0.0))
            for _ in range(cfg["num_layers"])
        )


class Vista(nn.Module):
    def __init__(self, cfg, enc_cfg: DINOv3ViTConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg["d_model"]
        self.encoder = DINOv3ViTModel(enc_cfg)
        self.encoder.config._attn_implementation = "eager"
        self.projector = Projector(enc_cfg.hidden_size, d)
        self.action_history = TwoLayer(4, cfg["action_hidden"], d, final_relu=True)
        self.decoder = Decoder(cfg)
        self.readout = nn.Embedding(2, d)
        self.distance_head = TwoLayer(d, cfg["head_hidden"], 1, final_relu=False)
        self.action_head = TwoLayer(d, cfg["head_hidden"], cfg["len_traj_pred"] * 4, final_relu=False)

    def encode(self, images):  # [N, 3, H, W] -> [N, T, d]
        enc = self.encoder.config
        n, _, hh, ww = images.shape
        h, w = hh // enc.patch_size, ww // enc.patch_size
        tok = self.encoder(images).last_hidden_state[:, 1 + enc.num_register_tokens:]
        fmap = tok.reshape(n, h, w, -1).permute(0, 3, 1, 2)
        return self.projector(fmap)

    def forward(self, obs_images, goal_image, history, use_action_history=True):
        b, k = obs_images.shape[:2]
        imgs = torch.cat((obs_images, goal_image[:, None]), dim=1).flatten(0, 1)  # (b, frame) order
        tok = self.encode(imgs)  # [b*(k+1), T, d]
        t = tok.shape[1]
        temb = self.decoder.temporal_embedding.weight
        img = tok.reshape(b, (k + 1) * t, -1) + temb.repeat_interleave(t, dim=0)[None]
        parts = [img]
        if use_action_history:
            parts.append(self.action_history(history) + temb[: k - 1][None])
        parts.append(self.readout.weight[None].expand(b, -1, -1))
        x = torch.cat(parts, dim=1)

        enc = self.encoder.config
        gw = obs_images.shape[-1] // enc.patch_size // 2
        idx = torch.arange(t).repeat(k + 1)
        rows, cols = idx // gw, idx % gw
        for layer in self.decoder.layers:
            x = layer(x, (k + 1) * t, rows, cols, self.cfg["rope_theta"])
        dist = self.distance_head(x[:, -2]).squeeze(-1)
        a = self.action_head(x[:, -1]).reshape(b, self.cfg["len_traj_pred"], 4)
        action = torch.cat((torch.cumsum(a[..., :2], dim=1), F.normalize(a[..., 2:], dim=-1)), dim=-1)
        return action, dist, x


def action_reduce(x, mask):
    while x.dim() > 1:
        x = x.mean(dim=-1)
    return (x * mask).mean() / (mask.mean() + 1e-2)


def losses(cfg, action_pred, dist_pred, action_label, dist_label, action_mask):
    lam, mu = cfg["loss_lambda"], cfg["loss_mu"]
    l_action = action_reduce(F.mse_loss(action_pred, action_label, reduction="none"), action_mask)
    l_dist = F.mse_loss(dist_pred, dist_label)
    total = lam * l_action + mu * (1 - lam) * l_dist
    cos = action_reduce(F.cosine_similarity(action_pred[:, :, :2], action_label[:, :, :2], dim=-1), action_mask)
    mcos = action_reduce(
        F.cosine_similarity(action_pred[:, :, :2].flatten(1), action_label[:, :, :2].flatten(1), dim=-1), action_mask
    )
    return {"loss_action": l_action, "loss_distance": l_dist, "loss_total": total, "cos_sim": cos, "multi_cos_sim": mcos}


# ------------------------------------------------------------------- state-dict names
def export_name(k):
    return "encoder." + k[len("encoder.model."):] if k.startswith("encoder.model.layer.") else k


def import_name(k):
    return "encoder.model." + k[len("encoder."):] if k.startswith("encoder.layer.") else k


def vista_state_dict(model):
    return {export_name(k): v.detach().clone().contiguous() for k, v in model.state_dict().items()}


def load_vista_state_dict(model, sd):
    model.load_state_dict({import_name(k): torch.as_tensor(v).float() for k, v in sd.items()}, strict=True)


def build(cfg, enc_dict):
    enc_cfg = DINOv3ViTConfig(attn_implementation="eager", **enc_dict)
    return Vista(cfg, enc_cfg).eval()


# ---------------------------------------------------------------------------- fixture
def perturb_vista_(model, seed):
    perturb_dinov3_(model.encoder, seed=1)  # same weights as tests/fixtures/dinov3/tiny
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.startswith("encoder."):
                continue
            if "norm" in name and name.endswith("weight"):
                v = 1.0 + 0.2 * (2 * torch.rand(p.shape, generator=g) - 1)
            elif name.endswith("bias"):
                v = 0.1 * torch.randn(p.shape, generator=g)
            elif name in ("decoder.temporal_embedding.weight", "readout.weight"):
                v = 0.5 * torch.randn(p.shape, generator=g)
            elif p.dim() >= 2:  # Linear / 1x1 Conv weights
                v = torch.randn(p.shape, generator=g) / math.sqrt(int(np.prod(p.shape[1:])))
            else:
                raise RuntimeError(name)
            p.copy_(v)


def make_inputs(cfg, b, seed):
    g = torch.Generator().manual_seed(seed)
    k, l = cfg["context_size"], cfg["len_traj_pred"]
    hh, ww = cfg["image_size"]
    obs = torch.randn(b, k, 3, hh, ww, generator=g)
    goal = torch.randn(b, 3, hh, ww, generator=g)
    th = 2 * math.pi * torch.rand(b, k - 1, generator=g)
    history = torch.cat((0.5 * torch.randn(b, k - 1, 2, generator=g), th.cos()[..., None], th.sin()[..., None]), -1)
    ta = 2 * math.pi * torch.rand(b, l, generator=g)
    action_label = torch.cat((torch.randn(b, l, 2, generator=g), ta.cos()[..., None], ta.sin()[..., None]), -1)
    dist_label = 10 * torch.rand(b, generator=g)
    action_mask = torch.tensor([1.0, 0.0, 1.0])
    return {
        "obs_images": obs,
        "goal_image": goal,
        "history": history,
        "action_label": action_label,
        "dist_label": dist_label,
        "action_mask": action_mask,
    }


def run_all(model, inp, with_grads):
    cfg = model.cfg
    model.zero_grad(set_to_none=True)
    action, dist, dec = model(inp["obs_images"], inp["goal_image"], inp["history"], use_action_history=True)
    ls = losses(cfg, action, dist, inp["action_label"], inp["dist_label"], inp["action_mask"])
    out = {"action_pred": action, "dist_pred": dist, "decoder_out": dec}
    out.update(ls)
    if with_grads:
        ls["loss_total"].backward()
        named = {export_name(n): p for n, p in model.named_parameters()}
        for n in GRAD_PARAMS:
            out["grad." + n] = named[n].grad
    with torch.no_grad():
        a2, d2, _ = model(inp["obs_images"], inp["goal_image"], inp["history"], use_action_history=False)
        l2 = losses(cfg, a2, d2, inp["action_label"], inp["dist_label"], inp["action_mask"])
    out.update({"noah.action_pred": a2, "noah.dist_pred": d2, "noah.loss_total": l2["loss_total"]})
    return {k: v.detach().float().contiguous() for k, v in out.items()}


def generate():
    os.makedirs(OUT, exist_ok=True)
    cfg = dict(TINY_CFG)
    model = build(cfg, TINY_KW)
    perturb_vista_(model, seed=11)
    enc_dict = model.encoder.config.to_diff_dict()  # what config.save_pretrained writes
    cfg_out = dict(cfg, encoder=enc_dict)
    with open(os.path.join(OUT, "config.json"), "w") as f:
        json.dump(cfg_out, f, indent=1, sort_keys=True)
        f.write("\n")

    sd = vista_state_dict(model)
    print("state dict (%d tensors, %d parameters):" % (len(sd), sum(v.numel() for v in sd.values())))
    for k, v in sd.items():
        print(f"   {k:55s} {tuple(v.shape)}")
    versions = {"torch_version": torch.__version__, "transformers_version": transformers.__version__,
                "numpy_version": np.__version__, "generator": "tools/vista_reference.py"}
    write_safetensors(sd, os.path.join(OUT, "model.safetensors"), metadata=versions)

    inp = make_inputs(cfg, b=3, seed=12)
    out = run_all(model, inp, with_grads=True)
    io = dict(inp)
    io.update(out)
    write_safetensors(io, os.path.join(OUT, "io.safetensors"), metadata=dict(
        versions, note="scalars are 0-d tensors; grad.* are d loss_total / d param (encoder names as in HF files)"))
    for k, v in io.items():
        extra = f" = {v.item():.6f}" if v.dim() == 0 else f"  max|.| {v.abs().max().item():.4g}"
        print(f"   io {k:55s} {tuple(v.shape)}{extra}")

    # self-check: reload what was written and re-run
    rc = check_export(os.path.join(OUT, "model.safetensors"), os.path.join(OUT, "io.safetensors"), quiet=True)
    assert rc == 0.0, rc


def check_export(model_path, io_path, cfg_path=None, quiet=False):
    from safetensors.torch import load_file

    if cfg_path is None:
        for c in (os.path.join(os.path.dirname(model_path), "config.json"),
                  os.path.join(os.path.dirname(io_path), "config.json")):
            if os.path.exists(c):
                cfg_path = c
                break
    with open(cfg_path) as f:
        cfg = json.load(f)
    enc = {k: v for k, v in cfg.pop("encoder").items() if k not in ("model_type", "architectures", "dtype",
                                                                        "torch_dtype", "transformers_version",
                                                                        "stage_names", "_attn_implementation_autoset")}
    model = build(cfg, enc)
    load_vista_state_dict(model, load_file(model_path))
    ref = load_file(io_path)
    inp = {k: ref[k] for k in ("obs_images", "goal_image", "history", "action_label", "dist_label", "action_mask")}
    got = run_all(model, inp, with_grads=any(k.startswith("grad.") for k in ref))
    worst = 0.0
    for k in sorted(ref):
        if k in inp or k not in got:
            continue
        d = (got[k] - ref[k]).abs().max().item()
        worst = max(worst, d)
        if not quiet:
            print(f"{k:55s} max abs diff {d:.3e}  (max|ref| {ref[k].abs().max().item():.3g})")
    if not quiet:
        print(f"worst max abs diff {worst:.3e}")
    return worst


FULL_CFG = dict(
    TINY_CFG,
    image_size=[192, 192],
    d_model=512,
    num_heads=8,
    num_layers=6,
    ff_mult=4,
    action_hidden=256,
    head_hidden=256,
    dropout=0.1,  # VistaConfig::default()
)
FULL_ENC = VITS16_KW  # the paper's ViT-S/16, as the Rust Dinov3Config::default()


def bench(iters=5):
    import time

    torch.use_deterministic_algorithms(False)
    threads = os.cpu_count() or 1
    torch.set_num_threads(threads)
    cfg = FULL_CFG
    model = build(cfg, FULL_ENC)

    def inputs(b):
        g = torch.Generator().manual_seed(b)
        k, l = cfg["context_size"], cfg["len_traj_pred"]
        hh, ww = cfg["image_size"]
        return (
            torch.randn(b, k, 3, hh, ww, generator=g),
            torch.randn(b, 3, hh, ww, generator=g),
            torch.randn(b, k - 1, 4, generator=g),
            torch.randn(b, l, 4, generator=g),
            10 * torch.rand(b, generator=g),
            torch.ones(b),
        )

    def median(f):
        f()  # warm-up, as benches/common.rs::time
        t = []
        for _ in range(iters):
            s = time.perf_counter()
            f()
            t.append(time.perf_counter() - s)
        return sorted(t)[len(t) // 2]

    obs, goal, hist, _, _, _ = inputs(5)
    model.eval()

    def infer():
        with torch.no_grad():
            model(obs, goal, hist)

    infer_s = median(infer)
    model.train()
    obs2, goal2, hist2, act2, dist2, mask2 = inputs(2)
    enc = [p for n, p in model.named_parameters() if n.startswith("encoder.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("encoder.")]
    opt = torch.optim.AdamW([{"params": enc, "lr": 3e-5}, {"params": rest, "lr": 3e-4}], weight_decay=0.01)

    def train():
        opt.zero_grad(set_to_none=True)
        action, dist, _ = model(obs2, goal2, hist2)
        losses(cfg, action, dist, act2, dist2, mask2)["loss_total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    train_s = median(train)
    print(json.dumps({"infer_b5_s": infer_s, "train_b2_s": train_s, "threads": threads, "iters": iters,
                      "torch": torch.__version__}))


def main():
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    if len(sys.argv) >= 2 and sys.argv[1] == "bench":
        bench(int(sys.argv[2]) if len(sys.argv) > 2 else 5)
    elif len(sys.argv) >= 2 and sys.argv[1] == "check-export":
        if len(sys.argv) not in (4, 5):
            sys.exit(__doc__)
        check_export(*sys.argv[2:])
    elif len(sys.argv) == 1:
        generate()
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
