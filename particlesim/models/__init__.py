"""The model families: one package per model (its class, kernels and scene sections).

Each package registers its model class with
:func:`particlesim.model_registry.register_model`; importing this package imports (and so
registers) every one of them.
"""
import importlib
import pkgutil

for _m in pkgutil.iter_modules(__path__):
    if _m.ispkg:
        importlib.import_module(f"{__name__}.{_m.name}")
