#!/usr/bin/env python3
"""Numeric reference fixtures for the DINOv3 ViT encoder port (vista-rs).

Run from the repository root:   python tools/dinov3_fixtures.py
Everything is deterministic (fixed seeds, CPU, float32, eager attention); rerunning
regenerates byte-identical tensors for the same torch/transformers versions.
Generated with torch 2.15.0, torchvision 0.29.2, transformers 5.27.1, numpy 2.4.6
(the versions actually used are also written into each safetensors file's metadata).

Writes under tests/fixtures/dinov3/:

tiny/model.safetensors, tiny/config.json
    A 2-layer DINOv3ViTModel (hidden 64, 4 heads, MLP 256, patch 16, 4 registers) with every
    parameter perturbed away from its default init, saved with `save_pretrained`, i.e. with the
    Hub checkpoint's key names (`layer.N.…`, no `model.` prefix; in memory the encoder layers
    are `model.layer.N.…`, transformers renames them on save/load).
tiny/io.safetensors
    pixel_values [2,3,32,48] (non-square: 2x3 patch grid), last_hidden_state [2,11,64],
    hidden_states.{0..2} (0 = embeddings output [CLS, R0..R3, patches] before any layer;
    i = output of layer i-1; the last one is BEFORE the final norm), rope_cos / rope_sin
    [6,16] (= [num_patches, head_dim], from model.rotary_emb, eval mode), and a square pair
    pixel_values_sq [2,3,64,64] / last_hidden_state_sq [2,21,64].
full/config.json, full/io.safetensors, full/weight_probe.json
    ViT-S/16 shape (hidden 384, 12 layers, 6 heads, MLP 1536, 4 registers) with weights from
    the SplitMix64 generator below (weights NOT saved; the Rust side regenerates them).
    io: pixel_values [1,3,192,192] (generator stream "pixel_values"), last_hidden_state
    [1,149,384]. weight_probe.json: first values of a few generated tensors.
preprocess/input.png, preprocess/expected.safetensors
    A synthetic 320x240 RGB image and the outputs of transformers' DINOv3ViTImageProcessor at
    192x192 and 112x160 (HxW), plus torchvision float-path references.
"""

import json
import math
import os
import sys

import numpy as np
import torch
import torchvision
import transformers
from PIL import Image
from torchvision.transforms import functional as TF
from transformers import DINOv3ViTConfig, DINOv3ViTImageProcessor, DINOv3ViTModel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fixture_io import write_safetensors  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "fixtures", "dinov3")

VERSIONS = {
    "torch": torch.__version__,
    "torchvision": torchvision.__version__,
    "transformers": transformers.__version__,
    "numpy": np.__version__,
}

TINY_KW = dict(
    hidden_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    intermediate_size=256,
    patch_size=16,
    num_register_tokens=4,
)

# The Hub config of facebook/dinov3-vits16-pretrain-lvd1689m. Note DINOv3ViTConfig()'s
# default num_register_tokens is 0, so it must be set explicitly.
VITS16_KW = dict(
    hidden_size=384,
    num_hidden_layers=12,
    num_attention_heads=6,
    intermediate_size=1536,
    patch_size=16,
    num_register_tokens=4,
    rope_theta=100.0,
    layerscale_value=1.0,
    query_bias=True,
    key_bias=False,
    value_bias=True,
    proj_bias=True,
    mlp_bias=True,
    use_gated_mlp=False,
    hidden_act="gelu",
    layer_norm_eps=1e-5,
    image_size=224,
    pos_embed_shift=None,
    pos_embed_jitter=None,
    pos_embed_rescale=2.0,
)

SEED = 20261213
MASK64 = (1 << 64) - 1
GAMMA = 0x9E3779B97F4A7C15


def hf_file_name(key: str) -> str:
    """In-memory state-dict key -> key as stored in HF checkpoint files."""
    return key[len("model."):] if key.startswith("model.layer.") else key


def hf_file_state_dict(model) -> dict:
    return {hf_file_name(k): v.detach().clone().contiguous() for k, v in model.state_dict().items()}


def meta(extra=None):
    m = {f"{k}_version": v for k, v in VERSIONS.items()}
    m["generator"] = "tools/dinov3_fixtures.py"
    if extra:
        m.update(extra)
    return m


def make_model(cfg_kw) -> DINOv3ViTModel:
    cfg = DINOv3ViTConfig(attn_implementation="eager", **cfg_kw)
    model = DINOv3ViTModel(cfg).eval()
    model.config._attn_implementation = "eager"
    return model


# ---------------------------------------------------------------- tiny model
def perturb_dinov3_(model: DINOv3ViTModel, seed: int) -> None:
    """Move every parameter away from its default init (fixed seed, moderate scale)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("lambda1"):  # layer scale
                v = 0.1 + 0.9 * torch.rand(p.shape, generator=g)
            elif "norm" in name and name.endswith("weight"):  # LayerNorm gamma
                v = 1.0 + 0.2 * (2 * torch.rand(p.shape, generator=g) - 1)
            elif name.endswith("bias"):
                v = 0.05 * torch.randn(p.shape, generator=g)
            elif name.split(".")[-1] in ("cls_token", "mask_token", "register_tokens"):
                v = torch.randn(p.shape, generator=g)
            elif p.dim() >= 2:  # Linear / Conv2d weights: std 1/sqrt(fan_in)
                fan_in = int(np.prod(p.shape[1:]))
                v = torch.randn(p.shape, generator=g) / math.sqrt(fan_in)
            else:
                raise RuntimeError(f"unhandled parameter {name}")
            p.copy_(v)


def tiny_fixtures():
    out = os.path.join(OUT, "tiny")
    os.makedirs(out, exist_ok=True)
    model = make_model(TINY_KW)
    perturb_dinov3_(model, seed=1)

    print("tiny: in-memory state_dict keys (model.state_dict()):")
    for k, v in model.state_dict().items():
        print(f"   {k:50s} {tuple(v.shape)}")
    model.save_pretrained(out, safe_serialization=True)
    from safetensors import safe_open

    with safe_open(os.path.join(out, "model.safetensors"), "pt") as f:
        file_keys = sorted(f.keys())
    assert set(file_keys) == set(hf_file_state_dict(model)), "unexpected file key names"
    print("tiny: keys in saved model.safetensors:", file_keys)

    # round-trip through from_pretrained (checks transformers' own key renaming)
    m2 = DINOv3ViTModel.from_pretrained(out, attn_implementation="eager").eval()

    g = torch.Generator().manual_seed(2)
    pv = torch.randn(2, 3, 32, 48, generator=g)
    pv_sq = torch.randn(2, 3, 64, 64, generator=g)
    with torch.no_grad():
        o = model(pv, output_hidden_states=True)
        o_sq = model(pv_sq)
        cos, sin = model.rotary_emb(pv)
        rt = (m2(pv).last_hidden_state - o.last_hidden_state).abs().max().item()
    print(f"tiny: from_pretrained round-trip max abs diff {rt}")
    assert rt == 0.0
    assert torch.equal(o.hidden_states[0], model.embeddings(pv))
    assert torch.equal(model.norm(o.hidden_states[-1]), o.last_hidden_state)
    print(f"tiny: rope cos/sin shape {tuple(cos.shape)} (num_patches, head_dim)")
    t = {
        "pixel_values": pv,
        "last_hidden_state": o.last_hidden_state,
        "rope_cos": cos,
        "rope_sin": sin,
        "pixel_values_sq": pv_sq,
        "last_hidden_state_sq": o_sq.last_hidden_state,
    }
    for i, h in enumerate(o.hidden_states):
        t[f"hidden_states.{i}"] = h
    t = {k: v.detach().float().contiguous() for k, v in t.items()}
    write_safetensors(
        t,
        os.path.join(out, "io.safetensors"),
        metadata=meta(
            {
                "hidden_states": "0 = embeddings output (before layer 0); i = output of layer i-1; "
                "last is before the final norm (last_hidden_state = norm(hidden_states[-1]))",
                "rope": "model.rotary_emb(pixel_values) in eval mode, shape [num_patches, head_dim]",
            }
        ),
    )
    for k, v in t.items():
        print(f"   io {k:24s} {tuple(v.shape)}")


# ---------------------------------------------------------- SplitMix64 generator
def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & MASK64
    return h


def splitmix64_outputs(seed: int, n: int) -> np.ndarray:
    """Outputs i = 0..n-1 of SplitMix64 started at state `seed` (output i = mix(seed + (i+1)*gamma))."""
    with np.errstate(over="ignore"):
        i = np.arange(1, n + 1, dtype=np.uint64)
        z = np.uint64(seed & MASK64) + i * np.uint64(GAMMA)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return z


def uniforms(seed: int, n: int) -> np.ndarray:
    return (splitmix64_outputs(seed, n) >> np.uint64(11)).astype(np.float64) * (2.0 ** -53)


def stream_seed(name: str) -> int:
    return (SEED ^ fnv1a64(name.encode())) & MASK64


def generated_tensor(name: str, shape) -> np.ndarray:
    n = int(np.prod(shape))
    u = uniforms(stream_seed(name), n)
    if name.endswith("layer_scale1.lambda1") or name.endswith("layer_scale2.lambda1"):
        v = 0.1 + 0.9 * u
    elif name.endswith("norm1.weight") or name.endswith("norm2.weight") or name == "norm.weight":
        v = 0.9 + 0.2 * u
    elif name == "pixel_values":
        v = (2.0 * u - 1.0) * math.sqrt(3.0)
    else:
        v = (2.0 * u - 1.0) * 0.02 * math.sqrt(3.0)
    return v.astype(np.float32).reshape(shape)


def self_check_generator():
    o = splitmix64_outputs(1234567, 2)
    assert [int(x) for x in o] == [6457827717110365317, 3203168211198807973], o
    assert fnv1a64(b"a") == 0xAF63DC4C8601EC8C
    # scalar reference implementation, for a few outputs of a real stream
    s = stream_seed("layer.0.norm1.weight")
    st = s
    for k in range(5):
        st = (st + GAMMA) & MASK64
        z = st
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        z = z ^ (z >> 31)
        assert z == int(splitmix64_outputs(s, 5)[k])
    print("generator self-check OK")


def full_fixtures():
    out = os.path.join(OUT, "full")
    os.makedirs(out, exist_ok=True)
    self_check_generator()
    model = make_model(VITS16_KW)
    cfg = model.config
    print("full: config fields set:", {k: getattr(cfg, k) for k in VITS16_KW})
    n_params = sum(p.numel() for p in model.parameters())
    print(f"full: {n_params} parameters in {len(model.state_dict())} tensors")
    assert n_params == 21_596_544 and len(model.state_dict()) == 211

    sd = model.state_dict()
    new_sd = {k: torch.from_numpy(generated_tensor(hf_file_name(k), tuple(v.shape))) for k, v in sd.items()}
    model.load_state_dict(new_sd, strict=True)
    probe_names = [
        "embeddings.patch_embeddings.weight",
        "layer.0.norm1.weight",
        "layer.11.layer_scale2.lambda1",
        "layer.3.attention.k_proj.weight",
        "embeddings.register_tokens",
        "norm.weight",
    ]
    fsd = hf_file_state_dict(model)
    probe = {
        "seed": SEED,
        "note": "first 4 float32 values (row-major) of generated tensors; names as in HF files",
        "tensors": {n: [float(x) for x in fsd[n].flatten()[:4].tolist()] for n in probe_names},
        "stream_seeds": {n: str(stream_seed(n)) for n in probe_names + ["pixel_values"]},
    }
    pv = torch.from_numpy(generated_tensor("pixel_values", (1, 3, 192, 192)))
    probe["tensors"]["pixel_values"] = [float(x) for x in pv.flatten()[:4].tolist()]
    with torch.no_grad():
        lhs = model(pv).last_hidden_state
    assert tuple(lhs.shape) == (1, 149, 384)
    print(f"full: last_hidden_state {tuple(lhs.shape)} mean {lhs.mean():.6f} std {lhs.std():.6f}")
    write_safetensors(
        {"pixel_values": pv.contiguous(), "last_hidden_state": lhs.contiguous()},
        os.path.join(out, "io.safetensors"),
        metadata=meta({"seed": str(SEED)}),
    )
    cfg.save_pretrained(out)
    with open(os.path.join(out, "weight_probe.json"), "w") as f:
        json.dump(probe, f, indent=1)
        f.write("\n")
    print("full: weight probe", json.dumps(probe["tensors"], indent=1))


# ------------------------------------------------------------------ preprocessing
def synthetic_image(w=320, h=240) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 255.0 * xx / (w - 1)
    g = 255.0 * yy / (h - 1)
    b = 127.5 + 127.5 * np.sin(2 * np.pi * (xx + yy) / 97.0)
    img = np.stack([r, g, b], axis=-1)
    # sharp edges: a bright rectangle, a dark disc, a vertical stripe pattern, a checker block
    img[40:100, 30:130] = [250, 240, 20]
    img[((xx - 230) ** 2 + (yy - 150) ** 2) < 45 ** 2] = [10, 20, 200]
    stripes = (xx >= 150) & (xx < 200) & (yy >= 20) & (yy < 80)
    img[stripes & ((xx.astype(int) // 3) % 2 == 0)] = [255, 255, 255]
    img[stripes & ((xx.astype(int) // 3) % 2 == 1)] = [0, 0, 0]
    checker = (xx >= 20) & (xx < 100) & (yy >= 160) & (yy < 220)
    img[checker & (((xx.astype(int) // 7) + (yy.astype(int) // 7)) % 2 == 0)] = [200, 30, 60]
    rng = np.random.default_rng(7)
    img = img + rng.normal(0.0, 6.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def preprocess_fixtures():
    out = os.path.join(OUT, "preprocess")
    os.makedirs(out, exist_ok=True)
    arr = synthetic_image()
    png = os.path.join(out, "input.png")
    Image.fromarray(arr, mode="RGB").save(png, optimize=True)
    img = Image.open(png).convert("RGB")
    assert np.array_equal(np.asarray(img), arr)

    mean = [0.485, 0.456, 0.406]
    std = [0.229, 0.224, 0.225]
    # the facebook/dinov3-vits16-pretrain-lvd1689m preprocessor settings, size overridden
    proc_kw = dict(
        do_resize=True,
        resample=2,  # PILImageResampling.BILINEAR
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=mean,
        image_std=std,
    )
    x_u8 = torch.from_numpy(arr).permute(2, 0, 1).contiguous()  # [3,240,320] uint8
    x_f = x_u8.float() / 255.0
    tensors = {}
    diffs = {}
    for h, w in [(192, 192), (112, 160)]:
        proc = DINOv3ViTImageProcessor(size={"height": h, "width": w}, **proc_kw)
        pv = proc(images=img, return_tensors="pt")["pixel_values"]
        assert tuple(pv.shape) == (1, 3, h, w), pv.shape
        tensors[f"pixel_values_{h}x{w}"] = pv[0].float().contiguous()
        flt = TF.normalize(
            TF.resize(x_f, [h, w], interpolation=TF.InterpolationMode.BILINEAR, antialias=True), mean, std
        )
        # uint8 path (what torchvision does if one resizes the uint8 tensor: rounds to uint8)
        u8 = TF.resize(x_u8, [h, w], interpolation=TF.InterpolationMode.BILINEAR, antialias=True)
        u8 = TF.normalize(u8.float() / 255.0, mean, std)
        diffs[f"{h}x{w}"] = {
            "processor_vs_float_path": (pv[0] - flt).abs().max().item(),
            "processor_vs_uint8_path": (pv[0] - u8).abs().max().item(),
        }
        if (h, w) == (192, 192):
            tensors["float_192x192"] = flt.contiguous()
    for k, d in diffs.items():
        print(f"preprocess {k}: max|processor - float path| = {d['processor_vs_float_path']:.3e}, "
              f"max|processor - uint8-resize path| = {d['processor_vs_uint8_path']:.3e}")
    write_safetensors(
        tensors,
        os.path.join(out, "expected.safetensors"),
        metadata=meta(
            {
                "input": "input.png, 320x240 (WxH) RGB uint8",
                "processor": "DINOv3ViTImageProcessor: x_u8 * (1/255) (float32) -> tvF.resize(bilinear, "
                "antialias=True) on float -> normalize ImageNet mean/std; tensors are [3,H,W]",
                "float_192x192": "torchvision resize(bilinear, antialias=True) of u8/255.0 then normalize",
                "max_abs_diffs": json.dumps(diffs),
            }
        ),
    )
    for k, v in tensors.items():
        print(f"   preprocess {k:22s} {tuple(v.shape)}")


def main():
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    print("versions:", VERSIONS)
    what = sys.argv[1:] or ["tiny", "full", "preprocess"]
    if "tiny" in what:
        tiny_fixtures()
    if "full" in what:
        full_fixtures()
    if "preprocess" in what:
        preprocess_fixtures()


if __name__ == "__main__":
    main()
