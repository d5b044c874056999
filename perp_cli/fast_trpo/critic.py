"""The critic's Adam loop of perp's TRPO update (``update = "fast"``, design §4.6) in one
compiled call: SB3's loop costs some 25 torch operations and 0.4-0.6 ms per minibatch of 128 on
these tiny layers, almost all of it dispatch; here a minibatch is three BLAS matrix
products and plain loops, about 0.15 ms.

float32 throughout, as torch's, with tanh computed in float64 and rounded (``_tanh``), so a
step agrees with the torch computation of it to float32 rounding, not bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_LN2 = math.log(2.0)
_INV_LN2 = 1.0 / _LN2


@njit(cache=True, error_model="numpy")
def _tanh(z):
    """tanh in place on a float32 array, computed in float64 as e/(e + 2) with
    e = expm1(2|x|): 2|x| = n·ln 2 + r, |r| ≤ ln 2 / 2, expm1(r) by its Taylor series to
    r⁹ (the next term is below 1e-10 of it), e = 2ⁿ·expm1(r) + 2ⁿ − 1. Within 0.5001 ulp of
    the exact tanh in float32 (torch's is within about 1.4), and plain arithmetic that the
    compiler vectorises, where libm's tanhf is a call per element."""
    flat = z.reshape(-1)
    for k in range(flat.shape[0]):
        x = np.float64(flat[k])
        y = 2.0 * min(abs(x), 10.0)  # tanh(10) is 1 in float32
        n = np.int64(y * _INV_LN2 + 0.5)
        r = y - np.float64(n) * _LN2
        e = r * (1.0 + r * (1 / 2 + r * (1 / 6 + r * (1 / 24 + r * (1 / 120 + r * (
            1 / 720 + r * (1 / 5040 + r * (1 / 40320 + r * (1 / 362880)))))))))  # fmt: skip
        scale = np.float64(np.int64(1) << n)
        e = scale * e + (scale - 1.0)
        t = e / (e + 2.0)
        flat[k] = np.float32(t if x >= 0 else -t)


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
    total = obs.shape[0]
    grad = np.zeros_like(weights)
    n_batches = (total + batch - 1) // batch
    losses = np.empty(orders.shape[0] * n_batches)
    k = 0
    for epoch in range(orders.shape[0]):
        for start in range(0, total, batch):
            stop = min(start + batch, total)
            a, r = _minibatch(obs, returns, orders[epoch], start, stop)
            acts = _forward(a, weights, dims, tanh)
            g, loss = _squared_error(acts[-1], r)
            losses[k] = loss
            k += 1
            _backward(acts, g, weights, grad, dims, tanh)
            step += 1.0
            _adam_step(weights, grad, exp_avg, exp_avg_sq, step, lr, beta1, beta2, eps)
    return step, losses


@njit(cache=True, error_model="numpy")
def _minibatch(obs, returns, order, start, stop):
    """The samples ``order[start:stop]``: their observations and returns, copied."""
    rows = stop - start
    a = np.empty((rows, obs.shape[1]), np.float32)
    r = np.empty(rows, np.float32)
    for i in range(rows):
        a[i] = obs[order[start + i]]
        r[i] = returns[order[start + i]]
    return a, r


@njit(cache=True, error_model="numpy")
def _forward(a, weights, dims, tanh):
    """Every layer's output, the minibatch ``a`` first and the value (rows × 1) last."""
    n_layers = dims.shape[0] - 1
    acts = [a]
    off = 0
    for layer in range(n_layers):
        fi, fo = dims[layer], dims[layer + 1]
        w = weights[off : off + fo * fi].reshape((fo, fi))
        b = weights[off + fo * fi : off + fo * fi + fo]
        z = np.dot(acts[layer], np.ascontiguousarray(w.T))
        for i in range(z.shape[0]):
            for j in range(fo):
                z[i, j] += b[j]
        if layer < n_layers - 1:
            if tanh:
                _tanh(z)
            else:
                for i in range(z.shape[0]):
                    for j in range(fo):
                        if z[i, j] < 0:
                            z[i, j] = 0
        acts.append(z)
        off += fo * fi + fo
    return acts


@njit(cache=True, error_model="numpy")
def _squared_error(out, r):
    """The mean squared error of the values ``out`` against the returns ``r`` (summed in
    float64), and its gradient with respect to ``out``."""
    rows = out.shape[0]
    g = np.empty((rows, 1), np.float32)
    sq = 0.0
    scale = np.float32(2.0 / rows)
    for i in range(rows):
        e = out[i, 0] - r[i]
        sq += e * e
        g[i, 0] = e * scale
    return g, sq / rows


@njit(cache=True, error_model="numpy")
def _backward(acts, g, weights, grad, dims, tanh):
    """Back-propagate the output gradient ``g`` through the layers: every weight's and
    bias's gradient into ``grad``, in ``weights``' order."""
    n_layers = dims.shape[0] - 1
    rows = g.shape[0]
    one = np.float32(1.0)
    off = 0
    for layer in range(n_layers):
        off += dims[layer + 1] * dims[layer] + dims[layer + 1]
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


@njit(cache=True, error_model="numpy")
def _adam_step(weights, grad, exp_avg, exp_avg_sq, step, lr, beta1, beta2, eps):
    """Adam's step number ``step`` on every parameter, in place (torch's single-tensor
    Adam in float32, its bias corrections computed in float64 and rounded)."""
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
