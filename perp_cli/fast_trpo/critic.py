"""The critic's Adam loop of perp's TRPO update (``update = "fast"``, design §4.6) in one compiled
call: SB3's loop costs some 25 torch operations and 0.4-0.6 ms per minibatch of 128 on
these tiny layers, almost all of it dispatch; here a minibatch is three BLAS matrix
products and plain loops, about 0.15 ms.

float32 throughout, as torch's; tanh is Eigen's float32 rational approximation, within 4
ulp of libm's (torch's own tanh is another such approximation), so a step agrees with the
torch computation of it to float32 rounding, not bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_TANH_LIMIT = np.float32(7.90531110763549805)
# Eigen's float32 tanh: a 13/6 rational approximation, within a few ulp of libm's tanhf.
_P = np.array(
    [
        -2.76076847742355e-16,
        2.00018790482477e-13,
        -8.60467152213735e-11,
        5.12229709037114e-08,
        1.48572235717979e-05,
        6.37261928875436e-04,
        4.89352455891786e-03,
    ],
    dtype=np.float32,
)
_Q = np.array(
    [1.19825839466702e-06, 1.18534705686654e-04, 2.26843463243900e-03, 4.89352518554385e-03],
    dtype=np.float32,
)


@njit(cache=True, error_model="numpy")
def _tanh(z):
    flat = z.reshape(-1)
    for k in range(flat.shape[0]):
        x = flat[k]
        x = _TANH_LIMIT if x > _TANH_LIMIT else x
        x = -_TANH_LIMIT if x < -_TANH_LIMIT else x
        x2 = x * x
        p = _P[0]
        for c in _P[1:]:
            p = p * x2 + c
        q = _Q[0]
        for c in _Q[1:]:
            q = q * x2 + c
        flat[k] = p * x / q


@njit(cache=True, error_model="numpy")
def fit_value_net(obs, returns, orders, batch, weights, exp_avg, exp_avg_sq, step,
                  lr, beta1, beta2, eps, dims, tanh):  # fmt: skip
    """Adam on the mean squared error of an MLP value net, minibatch by minibatch.

    ``weights``, ``exp_avg`` and ``exp_avg_sq`` are flat float32 in torch's order (each
    layer's weight (out × in) then bias, layer by layer; ``dims`` the widths from input to
    the one output), updated in place; ``orders`` one permutation of the samples per epoch,
    cut into minibatches of ``batch``; hidden layers tanh (else ReLU). Each step is torch's
    single-tensor Adam (``torch.optim.adam``) on the written-out gradient. Returns the step
    count after the last step and each minibatch's loss (before its step)."""
    n_layers = dims.shape[0] - 1
    total = obs.shape[0]
    grad = np.zeros_like(weights)
    n_batches = (total + batch - 1) // batch
    losses = np.empty(orders.shape[0] * n_batches)
    k = 0
    one = np.float32(1.0)
    for epoch in range(orders.shape[0]):
        for start in range(0, total, batch):
            stop = min(start + batch, total)
            rows = stop - start
            a = np.empty((rows, dims[0]), np.float32)
            r = np.empty(rows, np.float32)
            for i in range(rows):
                a[i] = obs[orders[epoch, start + i]]
                r[i] = returns[orders[epoch, start + i]]
            acts = [a]
            off = 0
            for layer in range(n_layers):
                fi, fo = dims[layer], dims[layer + 1]
                w = weights[off : off + fo * fi].reshape((fo, fi))
                b = weights[off + fo * fi : off + fo * fi + fo]
                z = np.dot(acts[layer], np.ascontiguousarray(w.T))
                for i in range(rows):
                    for j in range(fo):
                        z[i, j] += b[j]
                if layer < n_layers - 1:
                    if tanh:
                        _tanh(z)
                    else:
                        for i in range(rows):
                            for j in range(fo):
                                if z[i, j] < 0:
                                    z[i, j] = 0
                acts.append(z)
                off += fo * fi + fo
            out = acts[n_layers]
            g = np.empty((rows, 1), np.float32)
            sq = 0.0
            scale = np.float32(2.0 / rows)
            for i in range(rows):
                e = out[i, 0] - r[i]
                sq += e * e
                g[i, 0] = e * scale
            losses[k] = sq / rows
            k += 1
            for layer in range(n_layers - 1, -1, -1):
                fi, fo = dims[layer], dims[layer + 1]
                off -= fo * fi + fo
                if layer < n_layers - 1:
                    y = acts[layer + 1]
                    for i in range(rows):
                        for j in range(fo):
                            if tanh:
                                g[i, j] *= one - y[i, j] * y[i, j]
                            elif y[i, j] <= 0:
                                g[i, j] = 0
                gw = np.dot(np.ascontiguousarray(g.T), acts[layer])
                grad[off : off + fo * fi] = gw.reshape(-1)
                for j in range(fo):
                    s = np.float32(0.0)
                    for i in range(rows):
                        s += g[i, j]
                    grad[off + fo * fi + j] = s
                if layer > 0:
                    w = weights[off : off + fo * fi].reshape((fo, fi))
                    g = np.dot(g, w)
            step += 1.0
            step_size = np.float32(lr / (1.0 - beta1**step))
            bc2_sqrt = np.float32((1.0 - beta2**step) ** 0.5)
            b1, b2 = np.float32(1.0 - beta1), np.float32(beta2)
            c2 = np.float32(1.0 - beta2)
            e32 = np.float32(eps)
            for p in range(weights.shape[0]):
                m = exp_avg[p] + (grad[p] - exp_avg[p]) * b1
                v = exp_avg_sq[p] * b2 + grad[p] * grad[p] * c2
                exp_avg[p] = m
                exp_avg_sq[p] = v
                weights[p] -= step_size * m / (np.sqrt(v) / bc2_sqrt + e32)
    return step, losses
