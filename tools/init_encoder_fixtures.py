#!/usr/bin/env python3
"""Tiny Hugging Face DINOv3 folders for the `--init-encoder` tests (issue 16), written by
transformers' own `save_pretrained`, as a user's downloaded folder would be.

Run from the repository root:   python tools/init_encoder_fixtures.py
Writes tests/fixtures/dinov3/init/<variant>/{config.json, model.safetensors}:

same    the encoder of `VistaConfig::tiny` (hidden 32, 1 layer, 2 heads, MLP 64, patch 16,
        4 registers, rope_theta 100)
heads   4 heads and MLP 128 (different shapes and a different function)
rope    only rope_theta = 50 (same shapes, a different function)

Every parameter is perturbed away from transformers' default init, so a loaded folder is
distinguishable from a fresh model.
"""

import os

import torch
from transformers import DINOv3ViTConfig, DINOv3ViTModel

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "fixtures", "dinov3", "init")

BASE = dict(
    hidden_size=32,
    num_hidden_layers=1,
    num_attention_heads=2,
    intermediate_size=64,
    patch_size=16,
    num_register_tokens=4,
    rope_theta=100.0,
    pos_embed_rescale=2.0,
)

VARIANTS = {
    "same": {},
    "heads": dict(num_attention_heads=4, intermediate_size=128),
    "rope": dict(rope_theta=50.0),
}


def main():
    for i, (name, extra) in enumerate(VARIANTS.items()):
        torch.manual_seed(1000 + i)
        cfg = DINOv3ViTConfig(attn_implementation="eager", **{**BASE, **extra})
        model = DINOv3ViTModel(cfg).eval()
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.05)
        out = os.path.join(OUT, name)
        model.save_pretrained(out, safe_serialization=True)
        print("wrote", out)


if __name__ == "__main__":
    main()
