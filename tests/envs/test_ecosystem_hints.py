"""Without the optional packages the recipes answer with a one-line install hint, not a traceback."""

from __future__ import annotations

import importlib
import sys

import pytest

from hrlctf.envs import parallel_env

HINT = r'pip install -e "\.\[ecosystem\]"'


def test_sb3_module_without_stable_baselines3(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    monkeypatch.setitem(sys.modules, "stable_baselines3.common.torch_layers", None)
    monkeypatch.delitem(sys.modules, "hrlctf.envs.sb3", raising=False)
    with pytest.raises(ImportError, match=HINT) as e:
        importlib.import_module("hrlctf.envs.sb3")
    assert "\n" not in str(e.value) and e.value.__cause__ is None


def test_supersuit_recipes_without_supersuit(monkeypatch):
    from hrlctf.envs import ecosystem

    monkeypatch.setitem(sys.modules, "supersuit", None)
    with pytest.raises(ImportError, match=HINT):
        ecosystem.channels_last(parallel_env(preset="tiny"))
    with pytest.raises(ImportError, match=HINT):
        ecosystem.sb3_vec_env(preset="tiny")

