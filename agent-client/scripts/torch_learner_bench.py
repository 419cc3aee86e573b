#!/usr/bin/env python3
"""PyTorch counterpart of benches/learner.rs, on CPU with one thread.

Same net (605 -> [128, 64] -> V 1 / A 5 dueling, 86k params), same update: batch 128 drawn
uniformly from a 1e4-transition replay held in preallocated tensors, online forward on s and
s', target forward on s', double-DQN targets, Huber loss, backward, global-norm clip at 10,
Adam lr 5e-4. Single-state action selection: argmax of the online Q under no_grad.

Reports wall time (time.perf_counter) and on-CPU thread time (time.thread_time), the two
figures the Rust bench reports, because the bench machine is shared.

    python3 agent-client/scripts/torch_learner_bench.py [--seconds 5]
"""
import argparse
import time

import torch
import torch.nn as nn

torch.set_num_threads(1)


class Dueling(nn.Module):
    def __init__(self, n_in=605, trunk=(128, 64), actions=5):
        super().__init__()
        layers, w = [], n_in
        for h in trunk:
            layers += [nn.Linear(w, h), nn.ReLU()]
            w = h
        self.trunk = nn.Sequential(*layers)
        self.value = nn.Linear(w, 1)
        self.adv = nn.Linear(w, actions)

    def forward(self, x):
        h = self.trunk(x)
        a = self.adv(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


def timed(fn, seconds):
    """Runs fn repeatedly for about `seconds`; returns (wall s, cpu s) per call."""
    for _ in range(20):
        fn()
    n, w0, c0 = 0, time.perf_counter(), time.thread_time()
    while time.perf_counter() - w0 < seconds:
        for _ in range(10):
            fn()
        n += 10
    return (time.perf_counter() - w0) / n, (time.thread_time() - c0) / n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--input", type=int, default=355)
    args = ap.parse_args()
    torch.manual_seed(0)
    online, target = Dueling(args.input), Dueling(args.input)
    target.load_state_dict(online.state_dict())
    opt = torch.optim.Adam(online.parameters(), lr=5e-4)
    cap, batch, gamma = 10_000, 128, 0.95
    states = torch.rand(cap, args.input)
    next_states = torch.rand(cap, args.input)
    actions = torch.randint(0, 5, (cap,))
    rewards = torch.rand(cap) * 2 - 1
    dones = (torch.arange(cap) % 50 == 0).float()

    def update():
        idx = torch.randint(0, cap, (batch,))
        s, s2 = states[idx], next_states[idx]
        a, r, d = actions[idx], rewards[idx], dones[idx]
        q = online(s).gather(1, a[:, None])[:, 0]
        with torch.no_grad():
            a_star = online(s2).argmax(dim=1, keepdim=True)
            y = r + gamma * (1 - d) * target(s2).gather(1, a_star)[:, 0]
        loss = nn.functional.huber_loss(q, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(online.parameters(), 10.0)
        opt.step()

    x = torch.rand(1, args.input)

    def act():
        with torch.no_grad():
            return int(online(x).argmax())

    def act_inference():
        with torch.inference_mode():
            return int(online(x).argmax())

    u_wall, u_cpu = timed(update, args.seconds)
    f_wall, f_cpu = timed(act, args.seconds)
    i_wall, i_cpu = timed(act_inference, args.seconds)
    print(f"torch {torch.__version__}, 1 thread, {args.input}-[128,64]-(1,5) dueling, batch 128")
    print(f"torch update:            wall {u_wall * 1e3:7.3f} ms ({1 / u_wall:6.0f}/s)   "
          f"cpu {u_cpu * 1e3:7.3f} ms ({1 / u_cpu:6.0f}/s)")
    print(f"torch act (no_grad):     wall {f_wall * 1e6:7.1f} us             cpu {f_cpu * 1e6:7.1f} us")
    print(f"torch act (inference):   wall {i_wall * 1e6:7.1f} us             cpu {i_cpu * 1e6:7.1f} us")


if __name__ == "__main__":
    main()
