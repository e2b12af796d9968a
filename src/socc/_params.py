"""scikit-learn's estimator protocol without importing scikit-learn (1.5 s of every command).

:class:`Params` gives ``get_params``, ``set_params`` and the ``Name(changed=...)`` repr from the
``__init__`` signature, as ``sklearn.base.BaseEstimator`` does; objects using it work with
``sklearn.base.clone`` and in scikit-learn's meta-estimators' parameter handling. :func:`clone`
is the same construction (unfitted copy with deep-copied parameters) for socc's own use.
"""

from __future__ import annotations

import copy
import inspect


class Params:
    """Parameters are the ``__init__`` arguments, stored unchanged as attributes of the same name."""

    @classmethod
    def _param_names(cls):
        signature = inspect.signature(cls.__init__)
        return sorted(name for name, p in signature.parameters.items()
                      if name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD))

    def get_params(self, deep=True):
        out = {}
        for name in self._param_names():
            value = getattr(self, name)
            out[name] = value
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{name}__{key}", item) for key, item in value.get_params().items())
        return out

    def set_params(self, **params):
        valid = self._param_names()
        nested = {}
        for key, value in params.items():
            name, _, sub = key.partition("__")
            if name not in valid:
                raise ValueError(f"invalid parameter {name!r} for {type(self).__name__}; valid: {', '.join(valid)}")
            if sub:
                nested.setdefault(name, {})[sub] = value
            else:
                setattr(self, name, value)
        for name, sub in nested.items():
            getattr(self, name).set_params(**sub)
        return self

    def __repr__(self):
        signature = inspect.signature(type(self).__init__)
        changed = []
        for name in self._param_names():
            default = signature.parameters[name].default
            value = getattr(self, name)
            try:
                same = default is not inspect.Parameter.empty and bool(value == default)
            except (TypeError, ValueError):  # arrays and such compare elementwise
                same = False
            if not same:
                changed.append(f"{name}={value!r}")
        return f"{type(self).__name__}({', '.join(changed)})"


def clone(estimator):
    """An unfitted copy: the same class built from deep copies of the parameters (estimators
    among them cloned); objects without ``get_params`` are deep-copied."""
    if not hasattr(estimator, "get_params") or isinstance(estimator, type):
        return copy.deepcopy(estimator)
    params = {name: clone(value) for name, value in estimator.get_params(deep=False).items()}
    return type(estimator)(**params)
