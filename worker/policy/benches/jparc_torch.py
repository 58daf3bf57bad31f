"""PyTorch CPU reference of J-PARC's networks, for worker/policy/benches/jparc.rs.

Same architecture as worker/policy/src/calibrator/jparc/model.rs: the regime encoder (per-step MLP
7 -> hidden -> embed with ReLU, GRU, last hidden state) and the residual transformer
(nn.TransformerEncoderLayer: post-norm, ReLU, dropout 0, batch_first; per-type input
projections, slot embeddings, a linear head on the action tokens). Loads the weights the Rust
bench wrote, checks that its residuals match candle's, then times one chunk (encoder +
calibrator, batch 1) on one thread.

usage: jparc_torch.py WEIGHTS.safetensors INPUTS.safetensors CONFIG.json ITERS
prints one JSON line: {"ms_per_chunk": ..., "max_abs_diff": ..., "threads": 1}
"""
import json
import sys
import time

import torch
from safetensors.torch import load_file
from torch import nn


class Encoder(nn.Module):
    def __init__(self, mlp_hidden, embed, gru_hidden):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(7, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, embed), nn.ReLU())
        self.gru = nn.GRU(embed, gru_hidden, batch_first=True)

    def forward(self, dq):
        _, h = self.gru(self.mlp(dq))
        return h[0]


class Residual(nn.Module):
    def __init__(self, d, layers, heads, ff, history, chunk, d_u, state_dim, hist_dim):
        super().__init__()
        self.history, self.chunk = history, chunk
        self.current_proj = nn.Linear(state_dim, d)
        self.history_proj = nn.Linear(hist_dim, d)
        self.action_proj = nn.Linear(7, d)
        self.regime_proj = nn.Linear(d_u, d)
        self.slot_embedding = nn.Parameter(torch.zeros(1 + history + chunk + 1, d))
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(d, heads, ff, dropout=0.0, activation="relu", batch_first=True, norm_first=False)
            for _ in range(layers)
        )
        self.head = nn.Linear(d, 3)

    def forward(self, current, history, history_mask, actions, regime):
        t = torch.cat([
            self.current_proj(current).unsqueeze(1),
            self.history_proj(history),
            self.action_proj(actions),
            self.regime_proj(regime).unsqueeze(1),
        ], 1) + self.slot_embedding
        b = current.shape[0]
        ones = torch.ones(b, 1)
        keep = torch.cat([ones, history_mask, torch.ones(b, self.chunk), ones], 1)
        pad = keep < 0.5  # True = masked key
        for layer in self.layers:
            t = layer(t, src_key_padding_mask=pad)
        return self.head(t[:, 1 + self.history:1 + self.history + self.chunk])


def main():
    weights, inputs, config, iters = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    torch.set_num_threads(1)
    cfg = json.load(open(config))
    e, r = cfg["encoder"], cfg["residual"]
    enc = Encoder(e["mlp_hidden"], e["embed"], e["gru_hidden"])
    res = Residual(r["d_model"], r["layers"], r["heads"], r["ff"], r["history"], r["chunk"], e["gru_hidden"], 22, 32)
    w = load_file(weights)
    enc_sd = {k[len("encoder."):]: v for k, v in w.items() if k.startswith("encoder.") and "head" not in k}
    res_sd = {}
    for k, v in w.items():
        if not k.startswith("residual."):
            continue
        k = k[len("residual."):]
        k = k.replace("self_attn.in_proj.weight", "self_attn.in_proj_weight").replace("self_attn.in_proj.bias", "self_attn.in_proj_bias")
        res_sd[k] = v
    enc.load_state_dict(enc_sd, strict=True)
    res.load_state_dict(res_sd, strict=True)
    enc.eval()
    res.eval()
    x = load_file(inputs)
    args = (x["current"], x["history"], x["history_mask"], x["actions"])
    with torch.inference_mode():
        out = res(*args, enc(x["dq"]))
        diff = (out - x["candle_out"]).abs().max().item()
        for _ in range(max(3, iters // 10)):
            res(*args, enc(x["dq"]))
        t0 = time.perf_counter()
        for _ in range(iters):
            res(*args, enc(x["dq"]))
        dt = (time.perf_counter() - t0) / iters
    print(json.dumps({"ms_per_chunk": dt * 1e3, "max_abs_diff": diff, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
