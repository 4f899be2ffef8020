"""Registers impenv's environments whenever Gymnasium is imported (no ``import impenv`` needed).

Gymnasium 1.x has no plugin entry points, so the ``impenv-gym.pth`` file that the install puts
in site-packages calls :func:`install` at interpreter start. ``install`` only adds a meta-path
finder (nothing is imported); once the ``gymnasium.envs`` package has been executed, the finder
imports :mod:`impenv`, whose import only registers the environment ids. A failure here never
breaks Gymnasium: it is reported as a warning.
"""

from __future__ import annotations

import importlib.machinery
import sys
import warnings

_TRIGGER = "gymnasium.envs"


class _RegisterAfterGymnasium:
    """Meta-path finder (PEP 451 protocol) that wraps the loader of ``gymnasium.envs`` so that
    impenv registers right after it runs; it removes itself on first use."""

    def find_spec(self, name, path, target=None):
        if name != _TRIGGER:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            try:
                import impenv  # noqa: F401  (registers the impenv/* ids)
            except Exception as exc:  # never break gymnasium's import
                warnings.warn(f"impenv: environments not registered ({exc!r})", stacklevel=2)

        spec.loader.exec_module = exec_then_register
        return spec


def install() -> None:
    """Add the finder once (idempotent); does nothing if Gymnasium is already imported."""
    if _TRIGGER in sys.modules:
        import impenv  # noqa: F401

        return
    if not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterGymnasium())
