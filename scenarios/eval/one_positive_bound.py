#!/usr/bin/env python3
"""When can one positive scan confirm a cell on a field whose file says no false alarms?

RESULTS.md, "Confirmations a commander can act on": on the generated nominal fields with
`scan_requirement` 1 (N04, N15) greedy confirms on one positive (P = 1 under fa = 0), and the
belief does not. This prints, for N04's numbers, how many empty-cell looks without an
unexplained positive it takes before one positive reaches `confirm_posterior` (0.995):

- under today's rule: the false-alarm estimate (prior mean 1 % behind 200 pseudo-looks,
  `fa_floor`/`fa_strength`), raised by `confirm_fa_z` = 2 of its Beta sd;
- under a spike-and-slab weighing (the next step the issue's closing note names): the file's
  fa = 0 as one hypothesis at even prior odds, against the learned Beta(2, 198), weighed by
  their exact marginal likelihoods; the cell's posterior is their mixture.

Python 3 standard library only: `python3 scenarios/eval/one_positive_bound.py`.
"""
import math

PD = 0.58  # N04 detection_prob
FREE = 30 * 23 * (1 - 0.22)  # N04 cells, obstacle_ratio
PRIOR = 17 / FREE  # survivors over free cells
TARGET = 0.995
A, B = 2.0, 198.0  # the belief's fa prior: mean 0.01, 200 pseudo-looks


def logit(p):
    return math.log(p / (1 - p))


def one_positive_today(n):
    fa = A / (A + B + n)
    cautious = fa + 2 * math.sqrt(fa * (1 - fa) / (A + B + 1 + n))
    return 1 / (1 + math.exp(-(logit(PRIOR) + math.log(PD / cautious))))


def one_positive_spike_and_slab(n):
    # Bayes factor of fa = 0 against Beta(A, B) after n empty looks and no false positive:
    # 1 / E[(1 - fa)^n] = B(A, B) / B(A, B + n).
    log_bf = (math.lgamma(B + n + A) - math.lgamma(B + n)) - (math.lgamma(B + A) - math.lgamma(B))
    told = 1 / (1 + math.exp(-log_bf))
    return told + (1 - told) * one_positive_today(n)


def first_n(f):
    n = 0
    while f(n) < TARGET and n < 10**6:
        n += 10
    return n


print(f"N04: prior {PRIOR:.4f}, pd {PD}; a single positive confirms at P >= {TARGET} when fa <= "
      f"{PD * PRIOR / (1 - PRIOR) * math.exp(-logit(TARGET)):.2e}")
print(f"today's cautious rule: after {first_n(one_positive_today)} empty looks")
print(f"spike-and-slab at even odds: after {first_n(one_positive_spike_and_slab)} empty looks")
for n in (0, 500, 1000, 2000):
    print(f"  {n:5} looks: today {one_positive_today(n):.4f}, spike-and-slab "
          f"{one_positive_spike_and_slab(n):.4f}")
# The odds for the file that a one-positive confirmation from the first look would need.
need = (1 - one_positive_today(0)) / (1 - TARGET) - 1
print(f"from the first look: prior odds of {need:.0f}:1 for the file's fa = 0")
