#!/usr/bin/env python3
"""Writes agent-client/fixtures/dueling_grad.json: a reference double-DQN update from PyTorch.

A small dueling net (input 7, trunk [16, 8], no stream hidden layers, 5 actions), a batch of
6 transitions with terminals, random online and target weights. Computed in float64 from
float32-representable weights and inputs, so the Rust f32 learner can be compared at 1e-4
relative: Q-values, double-DQN targets (online argmax at s', target evaluates), Huber loss,
every parameter gradient, the global grad norm, and parameters after two clipped Adam steps.

Run from the repo root:  python3 agent-client/scripts/torch_grad_fixture.py
"""
import json
import os

import torch
import torch.nn as nn

SPEC = {"input": 7, "trunk": [16, 8], "value_hidden": [], "advantage_hidden": [], "actions": 5}
BATCH = 6
GAMMA = 0.95
LR = 5e-4
DELTA = 1.0
MAX_NORM = 0.5  # small so that clipping is exercised


def layers(spec):
    """(name, in, out) in the order of DuelingSpec::layers()."""
    out, w = [], spec["input"]
    for i, h in enumerate(spec["trunk"]):
        out.append((f"trunk.{i}", w, h))
        w = h
    for stream, hidden, n in (("value", spec["value_hidden"], 1),
                              ("advantage", spec["advantage_hidden"], spec["actions"])):
        ww = w
        for i, h in enumerate(hidden):
            out.append((f"{stream}.{i}", ww, h))
            ww = h
        out.append((f"{stream}.out", ww, n))
    return out


class Dueling(nn.Module):
    def __init__(self, spec):
        super().__init__()
        self.spec = spec
        self.names = [n for n, _, _ in layers(spec)]
        self.lin = nn.ModuleDict({n.replace(".", "_"): nn.Linear(i, o) for n, i, o in layers(spec)})

    def layer(self, name):
        return self.lin[name.replace(".", "_")]

    def forward(self, x):
        for i in range(len(self.spec["trunk"])):
            x = torch.relu(self.layer(f"trunk.{i}")(x))
        streams = []
        for stream, hidden in (("value", self.spec["value_hidden"]),
                               ("advantage", self.spec["advantage_hidden"])):
            h = x
            for i in range(len(hidden)):
                h = torch.relu(self.layer(f"{stream}.{i}")(h))
            streams.append(self.layer(f"{stream}.out")(h))
        v, a = streams
        return v + a - a.mean(dim=1, keepdim=True)

    def named(self):
        """Tensors in architecture order: NAME.weight [out, in] row-major, NAME.bias."""
        out = {}
        for n in self.names:
            out[f"{n}.weight"] = self.layer(n).weight
            out[f"{n}.bias"] = self.layer(n).bias
        return out


def flat(t):
    return [float(v) for v in t.detach().reshape(-1).tolist()]


def main():
    torch.manual_seed(1234)
    online = Dueling(SPEC)
    target = Dueling(SPEC)
    # Scale the weights up a little so Q-values spread and some TD errors exceed delta.
    with torch.no_grad():
        for net in (online, target):
            for p in net.parameters():
                p.mul_(2.0)
    online = online.double()
    target = target.double()
    g = torch.Generator().manual_seed(99)
    s = torch.randn(BATCH, SPEC["input"], generator=g).float().double()
    s2 = torch.randn(BATCH, SPEC["input"], generator=g).float().double()
    actions = torch.tensor([0, 4, 2, 1, 3, 2])
    rewards = torch.tensor([0.0, 1.5, -2.0, 3.0, 0.25, -0.5], dtype=torch.float64)
    dones = torch.tensor([0.0, 1.0, 0.0, 1.0, 0.0, 0.0], dtype=torch.float64)

    init_online = {k: flat(v) for k, v in online.named().items()}
    init_target = {k: flat(v) for k, v in target.named().items()}
    opt = torch.optim.Adam(online.parameters(), lr=LR)

    record = {}
    for step in (1, 2):
        q = online(s)
        with torch.no_grad():
            q_next_online = online(s2)
            q_next_target = target(s2)
            a_star = q_next_online.argmax(dim=1)
            y = rewards + GAMMA * (1.0 - dones) * q_next_target.gather(1, a_star[:, None])[:, 0]
        q_sa = q.gather(1, actions[:, None])[:, 0]
        loss = nn.functional.huber_loss(q_sa, y, delta=DELTA)
        opt.zero_grad()
        loss.backward()
        grads = {k: flat(v.grad) for k, v in online.named().items()}
        norm = torch.nn.utils.clip_grad_norm_(online.parameters(), MAX_NORM)
        opt.step()
        record[f"step{step}"] = {
            "q": flat(q),
            "q_next_online": flat(q_next_online),
            "q_next_target": flat(q_next_target),
            "a_star": [int(a) for a in a_star.tolist()],
            "targets": flat(y),
            "loss": float(loss.detach()),
            "td_abs_mean": float((q_sa - y).abs().mean().detach()),
            "grads": grads,
            "grad_norm": float(norm),
            "params_after": {k: flat(v) for k, v in online.named().items()},
        }

    out = {
        "generator": "agent-client/scripts/torch_grad_fixture.py",
        "torch": torch.__version__,
        "spec": SPEC,
        "gamma": GAMMA,
        "lr": LR,
        "huber_delta": DELTA,
        "max_grad_norm": MAX_NORM,
        "online": init_online,
        "target": init_target,
        "batch": {
            "states": flat(s),
            "actions": [int(a) for a in actions.tolist()],
            "rewards": flat(rewards),
            "next_states": flat(s2),
            "dones": [bool(d) for d in dones.tolist()],
        },
        **record,
    }
    path = os.path.join(os.path.dirname(__file__), "..", "fixtures", "dueling_grad.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(f"wrote {os.path.normpath(path)}: loss {record['step1']['loss']:.6f} "
          f"grad_norm {record['step1']['grad_norm']:.6f} a_star {record['step1']['a_star']}")


if __name__ == "__main__":
    main()
