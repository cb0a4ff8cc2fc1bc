"""The model registry: ``[scene] model`` name -> model class.

The lowest layer that knows about models: scene validation asks it for a model's sections,
the engine for the class to build. Models register themselves (:func:`register_model`)
when their package is imported; :func:`get_model` imports the built-in ones first, so a
model registered from outside the package (a test, a user's module) sits beside them.
"""
import difflib

#: name -> model class (a subclass of :class:`particlesim.engine.Engine`)
MODELS = {}


def register_model(name):
    """Class decorator: ``[scene] model = name`` runs this model class."""
    def deco(cls):
        prev = MODELS.get(name)
        if prev is not None and prev.__qualname__ != cls.__qualname__:
            raise ValueError(f"model {name!r} is already registered ({prev.__module__}.{prev.__qualname__})")
        cls.model_name = name
        MODELS[name] = cls
        return cls
    return deco


def _builtins():
    from . import models  # noqa: F401  (imports and so registers every built-in model)


def model_names():
    _builtins()
    return sorted(MODELS)


def get_model(name):
    """The class registered as ``name``; KeyError with the nearest names if there is none."""
    _builtins()
    try:
        return MODELS[name]
    except KeyError:
        near = difflib.get_close_matches(str(name), list(MODELS), n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise KeyError(f"no model {name!r}{hint}; models: {', '.join(sorted(MODELS))}") from None
