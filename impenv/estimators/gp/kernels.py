"""Composable covariance functions with named hyperparameters, and SE time derivatives.

Modelled on scikit-learn's ``gaussian_process/kernels.py``: kernels compose with ``+`` and ``*``,
expose ``hyperparameters``, ``get_params()``, a log-space ``theta`` vector with ``bounds``,
``__call__(X, Y=None, eval_gradient=False)`` and ``diag(X)``.

Squared-exponential convention
------------------------------
``SquaredExponential`` evaluates ``k(z, z') = variance * exp(-sum_i w_i (z_i - z'_i)**2)`` with
per-dimension weights ``w``. Two conventions map a length scale ``l`` to ``w``:

* ``"standard"`` (default, Rasmussen & Williams): ``w = 1 / (2 l**2)``, ``l`` in input units.
* ``"paper"`` (Medina et al., eq. 16): ``w = 1 / l``, i.e. ``exp(-(z-z')^T diag(l)^-1 (z-z'))``
  without the 1/2 and with ``l`` in squared input units.

``paper_to_standard_length_scale`` / ``standard_to_paper_length_scale`` convert between them.

Time derivatives through theta(t)
---------------------------------
For a desired trajectory ``x_d(theta(t))`` with an SE prior, ``SquaredExponential.time_derivatives``
returns ``d^(i+j) k(theta(t), theta'(t')) / dt^i dt'^j`` for ``i, j <= 2`` by the chain rule, given
``theta``, ``theta_dot`` and ``theta_ddot`` at both arguments (a
:class:`~impenv.estimators.gp.inputs.ThetaPath`, built by
:func:`~impenv.estimators.gp.inputs.theta_path`).
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from impenv.estimators.gp.inputs import ThetaPath


def paper_to_standard_length_scale(length_scale_paper: np.ndarray | float) -> np.ndarray:
    """Paper (eq. 16, ``w = 1/l``) to standard (``w = 1/(2 l^2)``) length scale: sqrt(l/2)."""
    return np.sqrt(np.asarray(length_scale_paper, dtype=np.float64) / 2.0)


def standard_to_paper_length_scale(length_scale: np.ndarray | float) -> np.ndarray:
    """Standard (``w = 1/(2 l^2)``) to paper (eq. 16, ``w = 1/l``) length scale: 2 l^2."""
    return 2.0 * np.asarray(length_scale, dtype=np.float64) ** 2


# ----------------------------------------------------------------------------------------------
# Kernel base classes
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hyperparameter:
    """A named kernel hyperparameter; ``bounds`` are in natural (not log) units."""

    name: str
    n_elements: int
    bounds: tuple[float, float]
    fixed: bool = False


class Kernel:
    """Base class: subclasses implement ``hyperparameters``, ``__call__`` and ``diag``."""

    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        return []

    def get_params(self) -> dict[str, np.ndarray]:
        """Hyperparameter values by name (natural units)."""
        return {h.name: np.atleast_1d(self._get(h.name)).copy() for h in self.hyperparameters}

    def set_params(self, **params: float | np.ndarray) -> Kernel:
        names = {h.name for h in self.hyperparameters}
        for k, v in params.items():
            if k not in names:
                raise ValueError(f"unknown hyperparameter {k!r}; allowed: {sorted(names)}")
            self._set(k, v)
        return self

    def _get(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=np.float64)

    def _set(self, name: str, value: float | np.ndarray) -> None:
        old = np.asarray(getattr(self, name))
        new = np.asarray(value, dtype=np.float64)
        setattr(self, name, float(new.reshape(-1)[0]) if old.ndim == 0 else new.reshape(old.shape))

    @property
    def n_dims(self) -> int:
        return sum(h.n_elements for h in self.hyperparameters if not h.fixed)

    @property
    def theta(self) -> np.ndarray:
        """Log of the free hyperparameters, flattened in ``hyperparameters`` order."""
        vals = [
            np.log(np.atleast_1d(self._get(h.name))) for h in self.hyperparameters if not h.fixed
        ]
        return np.concatenate(vals) if vals else np.zeros(0)

    @theta.setter
    def theta(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.n_dims,):
            raise ValueError(f"theta must have shape ({self.n_dims},), got {theta.shape}")
        i = 0
        for h in self.hyperparameters:
            if h.fixed:
                continue
            self._set(h.name, np.exp(theta[i : i + h.n_elements]))
            i += h.n_elements

    @property
    def bounds(self) -> np.ndarray:
        """Log-space bounds (n_dims, 2) of ``theta``."""
        rows = [
            np.log(h.bounds)
            for h in self.hyperparameters
            if not h.fixed
            for _ in range(h.n_elements)
        ]
        return np.array(rows).reshape(-1, 2)

    def clone_with_theta(self, theta: np.ndarray) -> Kernel:
        k = copy.deepcopy(self)
        k.theta = theta
        return k

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def diag(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __add__(self, other: Kernel | float) -> Kernel:
        return Sum(self, other if isinstance(other, Kernel) else ConstantKernel(other))

    def __radd__(self, other: float) -> Kernel:
        return Sum(ConstantKernel(other), self)

    def __mul__(self, other: Kernel | float) -> Kernel:
        return Product(self, other if isinstance(other, Kernel) else ConstantKernel(other))

    def __rmul__(self, other: float) -> Kernel:
        return Product(ConstantKernel(other), self)

    def __repr__(self) -> str:
        inner = ", ".join(
            f"{h.name}={np.round(self._get(h.name), 6).tolist()}" for h in self.hyperparameters
        )
        return f"{type(self).__name__}({inner})"


def _x2(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X[:, None] if X.ndim == 1 else X


class _Binary(Kernel):
    def __init__(self, k1: Kernel, k2: Kernel) -> None:
        self.k1 = k1
        self.k2 = k2

    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        out = []
        for pre, k in (("k1__", self.k1), ("k2__", self.k2)):
            out += [
                Hyperparameter(pre + h.name, h.n_elements, h.bounds, h.fixed)
                for h in k.hyperparameters
            ]
        return out

    def _split(self, name: str) -> tuple[Kernel, str]:
        pre, rest = name.split("__", 1)
        return (self.k1 if pre == "k1" else self.k2), rest

    def _get(self, name: str) -> np.ndarray:
        k, rest = self._split(name)
        return k._get(rest)

    def _set(self, name: str, value: float | np.ndarray) -> None:
        k, rest = self._split(name)
        k._set(rest, value)

    def __repr__(self) -> str:
        op = " + " if isinstance(self, Sum) else " * "
        return f"{self.k1!r}{op}{self.k2!r}"


class Sum(_Binary):
    """``k1 + k2``."""

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        if not eval_gradient:
            return self.k1(X, Y) + self.k2(X, Y)
        K1, G1 = self.k1(X, Y, eval_gradient=True)
        K2, G2 = self.k2(X, Y, eval_gradient=True)
        return K1 + K2, np.concatenate([G1, G2], axis=2)

    def diag(self, X: np.ndarray) -> np.ndarray:
        return self.k1.diag(X) + self.k2.diag(X)


class Product(_Binary):
    """``k1 * k2`` (elementwise)."""

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        if not eval_gradient:
            return self.k1(X, Y) * self.k2(X, Y)
        K1, G1 = self.k1(X, Y, eval_gradient=True)
        K2, G2 = self.k2(X, Y, eval_gradient=True)
        return K1 * K2, np.concatenate([G1 * K2[..., None], G2 * K1[..., None]], axis=2)

    def diag(self, X: np.ndarray) -> np.ndarray:
        return self.k1.diag(X) * self.k2.diag(X)


class ConstantKernel(Kernel):
    """``k(x, x') = constant_value``."""

    def __init__(
        self,
        constant_value: float = 1.0,
        bounds: tuple[float, float] = (1e-8, 1e8),
        fixed: bool = False,
    ) -> None:
        self.constant_value = float(constant_value)
        self._bounds = bounds
        self._fixed = fixed

    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        return [Hyperparameter("constant_value", 1, self._bounds, self._fixed)]

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        X = _x2(X)
        m = X.shape[0] if Y is None else _x2(Y).shape[0]
        K = np.full((X.shape[0], m), self.constant_value)
        if eval_gradient:
            G = K[..., None] if not self._fixed else np.zeros((X.shape[0], m, 0))
            return K, G
        return K

    def diag(self, X: np.ndarray) -> np.ndarray:
        return np.full(_x2(X).shape[0], self.constant_value)


class WhiteKernel(Kernel):
    """``noise_level`` on the diagonal of ``k(X)`` (Y None); zero between distinct input sets."""

    def __init__(
        self,
        noise_level: float = 1e-2,
        bounds: tuple[float, float] = (1e-10, 1e4),
        fixed: bool = False,
    ) -> None:
        self.noise_level = float(noise_level)
        self._bounds = bounds
        self._fixed = fixed

    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        return [Hyperparameter("noise_level", 1, self._bounds, self._fixed)]

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        X = _x2(X)
        if Y is None:
            K = self.noise_level * np.eye(X.shape[0])
        else:
            K = np.zeros((X.shape[0], _x2(Y).shape[0]))
        if eval_gradient:
            G = K[..., None] if not self._fixed else np.zeros((*K.shape, 0))
            return K, G
        return K

    def diag(self, X: np.ndarray) -> np.ndarray:
        return np.full(_x2(X).shape[0], self.noise_level)


# ----------------------------------------------------------------------------------------------
# Squared exponential and its derivatives
# ----------------------------------------------------------------------------------------------


class _Dual:
    """Forward-mode value + gradient (leading parameter axis) supporting + - * only."""

    __slots__ = ("grad", "val")

    def __init__(self, val: np.ndarray, grad: np.ndarray) -> None:
        self.val = val
        self.grad = grad

    def __add__(self, o):
        if isinstance(o, _Dual):
            return _Dual(self.val + o.val, self.grad + o.grad)
        return _Dual(self.val + o, self.grad)

    __radd__ = __add__

    def __neg__(self):
        return _Dual(-self.val, -self.grad)

    def __sub__(self, o):
        return self + (-o)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if isinstance(o, _Dual):
            return _Dual(self.val * o.val, self.grad * o.val + self.val * o.grad)
        return _Dual(self.val * o, self.grad * o)

    __rmul__ = __mul__


ALL_ORDERS = tuple((i, j) for i in range(3) for j in range(3))


class SquaredExponential(Kernel):
    """ARD squared exponential ``variance * exp(-sum_i w_i (z_i - z'_i)^2)``.

    ``convention="standard"``: ``w = 1/(2 length_scale^2)`` (length scale in input units);
    ``convention="paper"``: ``w = 1/length_scale`` (Medina et al. eq. 16, squared input units).
    ``length_scale`` is a scalar (isotropic) or one value per input dimension.
    """

    def __init__(
        self,
        variance: float = 1.0,
        length_scale: float | np.ndarray = 1.0,
        convention: str = "standard",
        variance_bounds: tuple[float, float] = (1e-10, 1e6),
        length_scale_bounds: tuple[float, float] = (1e-4, 1e3),
        fixed: Iterable[str] = (),
    ) -> None:
        if convention not in ("standard", "paper"):
            raise ValueError(f"convention must be 'standard' or 'paper', got {convention!r}")
        ls = np.asarray(length_scale, dtype=np.float64)
        if variance <= 0 or np.any(ls <= 0):
            raise ValueError("variance and length_scale must be positive")
        self.variance = float(variance)
        self.length_scale = float(ls) if ls.ndim == 0 else ls.reshape(-1).copy()
        self.convention = convention
        self.variance_bounds = variance_bounds
        self.length_scale_bounds = length_scale_bounds
        self.fixed = tuple(fixed)

    @property
    def anisotropic(self) -> bool:
        return np.ndim(self.length_scale) == 1

    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        n_ls = len(self.length_scale) if self.anisotropic else 1
        return [
            Hyperparameter("variance", 1, self.variance_bounds, "variance" in self.fixed),
            Hyperparameter(
                "length_scale", n_ls, self.length_scale_bounds, "length_scale" in self.fixed
            ),
        ]

    def weights(self, p: int) -> np.ndarray:
        """Per-dimension weights w (p,) of the exponent."""
        ls = np.broadcast_to(np.asarray(self.length_scale, dtype=np.float64), (p,))
        if self.anisotropic and len(self.length_scale) != p:
            raise ValueError(
                f"length_scale has {len(self.length_scale)} entries, inputs have {p} dims"
            )
        return 1.0 / ls if self.convention == "paper" else 0.5 / ls**2

    def _wsq(self, X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> np.ndarray:
        Xw = X * w
        d = (Xw * X).sum(1)[:, None] + (Y * w * Y).sum(1)[None, :] - 2.0 * Xw @ Y.T
        return np.maximum(d, 0.0)

    def __call__(
        self, X: np.ndarray, Y: np.ndarray | None = None, eval_gradient: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        X = _x2(X)
        Yv = X if Y is None else _x2(Y)
        w = self.weights(X.shape[1])
        K = self.variance * np.exp(-self._wsq(X, Yv, w))
        if not eval_gradient:
            return K
        grads = []
        if "variance" not in self.fixed:
            grads.append(K[..., None])
        if "length_scale" not in self.fixed:
            # d k / d log l_i = c * w_i r_i^2 k, c = 2 (standard) or 1 (paper)
            c = 1.0 if self.convention == "paper" else 2.0
            R2 = (X[:, None, :] - Yv[None, :, :]) ** 2 * w
            G = c * K[..., None] * R2
            grads.append(G if self.anisotropic else G.sum(-1, keepdims=True))
        return K, (np.concatenate(grads, axis=2) if grads else np.zeros((*K.shape, 0)))

    def diag(self, X: np.ndarray) -> np.ndarray:
        return np.full(_x2(X).shape[0], self.variance)

    def gradient_x1(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """dk(x, y)/dx (n, m, p)."""
        X, Y = _x2(X), _x2(Y)
        w = self.weights(X.shape[1])
        K = self(X, Y)
        return -2.0 * (X[:, None, :] - Y[None, :, :]) * w * K[..., None]

    def time_derivatives(
        self,
        P1: ThetaPath,
        P2: ThetaPath,
        orders: Iterable[tuple[int, int]] = ALL_ORDERS,
        diagonal: bool = False,
        length_scale_gradient: bool = False,
    ) -> dict[tuple[int, int], np.ndarray] | dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
        """``{(i, j): d^(i+j) k(theta(t), theta'(t')) / dt^i dt'^j}`` for i, j in {0, 1, 2}.

        Chain rule through theta(t) (first argument, path ``P1``) and theta'(t') (``P2``)::

            dk/dt       = dtheta^T grad_theta k
            d^2k/dt^2   = dtheta^T H dtheta + ddtheta^T grad_theta k

        and likewise for t'. Pairwise (n, m) matrices, or with ``diagonal=True`` the (n,) values at
        row-aligned pairs (P1 and P2 with equal n). With ``length_scale_gradient`` each entry is
        ``(value, grad)`` where ``grad`` (q, ...) holds exact derivatives w.r.t. log length scale
        (q = number of length-scale entries); the variance gradient is simply ``value``.
        """
        orders = tuple(orders)
        need_p = any(i == 2 for i, _ in orders)
        need_q = any(j == 2 for _, j in orders)
        if (need_p and P1.ddtheta is None) or (need_q and P2.ddtheta is None):
            raise ValueError("second time derivatives of theta are required for order-2 terms")
        th1, th2 = _x2(P1.theta), _x2(P2.theta)
        p = th1.shape[1]
        w = self.weights(p)
        a, b = _x2(P1.dtheta), _x2(P2.dtheta)
        pp = _x2(P1.ddtheta) if need_p else np.zeros_like(th1)
        qq = _x2(P2.ddtheta) if need_q else np.zeros_like(th2)

        if diagonal:
            r = th1 - th2  # (n, p)

            def alpha(u, first):
                return -2.0 * (u * w * r).sum(1)

            def beta(u, v, kind):
                return -2.0 * (u * w * v).sum(1)

            wsq = (r * r * w).sum(1)
        else:

            def alpha(u, first):
                # -2 sum_i u_i w_i (th1_i - th2_i); u of the first (n) or second (m) argument
                if first:
                    uw = u * w
                    return -2.0 * ((uw * th1).sum(1)[:, None] - uw @ th2.T)
                uw = u * w
                return -2.0 * (th1 @ uw.T - (uw * th2).sum(1)[None, :])

            def beta(u, v, kind):
                # kind: "11" both first-arg (n,1), "22" both second (1,m), "12" first/second (n,m)
                if kind == "11":
                    return -2.0 * (u * w * v).sum(1)[:, None]
                if kind == "22":
                    return -2.0 * (u * w * v).sum(1)[None, :]
                return -2.0 * (u * w) @ v.T

            wsq = self._wsq(th1, th2, w)

        f = self.variance * np.exp(-wsq)

        if length_scale_gradient:
            # Exact forward-mode derivatives w.r.t. log length scale: d w_i / d log l_i = -c w_i.
            dw = -(1.0 if self.convention == "paper" else 2.0) * w  # (p,)
            r_ = r if diagonal else th1[:, None, :] - th2[None, :, :]  # (n, p) or (n, m, p)

            def gsum(G: np.ndarray) -> np.ndarray:  # (..., p) -> (q, ...)
                G = np.moveaxis(G, -1, 0)
                return G if self.anisotropic else G.sum(0, keepdims=True)

            f = _Dual(f, gsum(-(r_ * r_) * dw * f[..., None]))

            def alpha_f(u, first):
                uu = u if diagonal else (u[:, None, :] if first else u[None, :, :])
                return _Dual(alpha(u, first), gsum(-2.0 * uu * r_ * dw))

            def beta_f(u, v, kind):
                if diagonal or kind == "12":
                    g = -2.0 * u * v * dw if diagonal else -2.0 * u[:, None, :] * v[None, :, :] * dw
                elif kind == "11":
                    g = (-2.0 * u * v * dw)[:, None, :]
                else:
                    g = (-2.0 * u * v * dw)[None, :, :]
                return _Dual(beta(u, v, kind), gsum(g))

        else:
            alpha_f, beta_f = alpha, beta

        cache: dict[str, object] = {}

        def A(name):
            if name not in cache:
                u, first = {"a": (a, True), "p": (pp, True), "b": (b, False), "q": (qq, False)}[
                    name
                ]
                cache[name] = alpha_f(u, first)
            return cache[name]

        def B(n1, n2):
            key = n1 + n2
            if key not in cache:
                vec = {"a": a, "p": pp, "b": b, "q": qq}
                kind = ("1" if n1 in "ap" else "2") + ("1" if n2 in "ap" else "2")
                cache[key] = beta_f(vec[n1], vec[n2], kind)
            return cache[key]

        # Directional r-derivatives of f = variance exp(-r^T W r) along u, v, ...: with
        # alpha_u = -2 u^T W r and beta_uv = -2 u^T W v,
        #   D(u) = f a_u, D(u,v) = f (a_u a_v + b_uv),
        #   D(u,v,w) = f (a_u a_v a_w + b_uv a_w + b_uw a_v + b_vw a_u), D(u,v,w,z) likewise.
        # Derivatives w.r.t. theta' flip the sign per order (k depends on r = theta - theta'):
        #   k10 = D(a), k01 = -D(b), k20 = D(a,a) + D(p), k02 = D(b,b) - D(q), k11 = -D(a,b),
        #   k21 = -D(a,a,b) - D(p,b), k12 = D(a,b,b) - D(a,q),
        #   k22 = D(a,a,b,b) - D(a,a,q) + D(p,b,b) - D(p,q).
        # Evaluated below in factored form (shared products), then multiplied by f.
        def prod(key, x, y):
            if key not in cache:
                cache[key] = x * y
            return cache[key]

        out = {}
        for o in orders:
            if o not in ALL_ORDERS:
                raise ValueError(f"orders must be pairs in {{0,1,2}}^2, got {o}")
            Aa = A("a") if o[0] else None
            Ab = A("b") if o[1] else None
            if o == (0, 0):
                v = f
            elif o == (1, 0):
                v = f * Aa
            elif o == (0, 1):
                v = -(f * Ab)
            elif o == (2, 0):
                v = f * (prod("aa*", Aa, Aa) + B("a", "a") + A("p"))
            elif o == (0, 2):
                v = f * (prod("bb*", Ab, Ab) + B("b", "b") - A("q"))
            elif o == (1, 1):
                v = -(f * (prod("ab*", Aa, Ab) + B("a", "b")))
            elif o == (2, 1):
                aa, Bab = prod("aa*", Aa, Aa), B("a", "b")
                poly = (aa + B("a", "a") + A("p")) * Ab + 2.0 * (Bab * Aa) + B("p", "b")
                v = -(f * poly)
            elif o == (1, 2):
                bb, Bab = prod("bb*", Ab, Ab), B("a", "b")
                poly = (bb + B("b", "b") - A("q")) * Aa + 2.0 * (Bab * Ab) - B("a", "q")
                v = f * poly
            else:  # (2, 2)
                aa, bb, ab = prod("aa*", Aa, Aa), prod("bb*", Ab, Ab), prod("ab*", Aa, Ab)
                Baa, Bbb, Bab = B("a", "a"), B("b", "b"), B("a", "b")
                Ap, Aq = A("p"), A("q")
                sa = aa + Baa + Ap  # D(a,a) + D(p) without f
                sb = bb + Bbb - Aq  # D(b,b) - D(q) without f
                poly = (
                    sa * sb
                    + 4.0 * (Bab * ab)
                    + 2.0 * (Bab * Bab)
                    - 2.0 * (B("a", "q") * Aa)
                    + 2.0 * (B("p", "b") * Ab)
                    - B("p", "q")
                )
                v = f * poly
            out[o] = (v.val, v.grad) if isinstance(v, _Dual) else v
        return out
