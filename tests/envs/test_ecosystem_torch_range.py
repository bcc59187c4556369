"""The torch range of the extras: its lower bound is justified and the code uses no torch API newer than it.

The rl/ecosystem/test extras accept ``torch>=LOW,<3`` (so installing hrlctf into an existing SB3 or
CleanRL environment keeps its torch); CI installs the tested version first. Every torch name the
package uses (``torch.x.y`` attribute chains and imports, through aliases like ``nn`` and ``F``) must be
in :data:`SINCE`, the torch release that introduced it, and none may be newer than ``LOW``: a new name
fails here until its first release is recorded (and the bound raised if needed).
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src" / "hrlctf"

# torch release that introduced each name the code uses (the stable API; 1.0 for the original core)
SINCE: dict[str, tuple[int, int]] = {
    **{f"torch.{n}": (1, 0) for n in (
        "Tensor", "arange", "bool", "cat", "einsum", "empty", "float32",
        "device", "equal", "from_numpy", "full_like", "get_rng_state", "int64",
        "load",
        "log_softmax", "manual_seed", "min", "multinomial", "no_grad", "nonzero", "ones", "ones_like", "save",
        "set_num_threads", "set_rng_state", "softmax", "sqrt", "uint8", "where", "zeros", "zeros_like", "cuda",
        "cuda.is_available", "nn", "nn.Module", "nn.Parameter", "nn.functional", "nn.utils", "optim",
        "optim.Adam", "optim.Optimizer", "Generator", "as_tensor", "__version__", "nn.Sequential", "nn.Conv2d",
        "nn.Linear", "nn.ReLU", "nn.Flatten", "nn.functional.relu", "nn.functional.linear", "nn.init",
        "nn.functional.softmax", "nn.functional.log_softmax", "nn.functional.conv2d", "nn.functional.pad",
        "nn.LayerNorm", "nn.ModuleList", "nn.Identity", "nn.Embedding", "nn.GELU", "nn.init.orthogonal_",
        "nn.init.zeros_", "nn.init.constant_", "nn.functional.gelu", "nn.functional.cross_entropy",
        "nn.functional.mse_loss", "nn.functional.one_hot", "nn.functional.layer_norm", "nn.functional.softplus",
        "nn.functional.interpolate", "nn.functional.silu", "nn.SiLU", "nn.functional.kl_div",
        "nn.functional.smooth_l1_loss", "nn.functional.logsigmoid", "nn.functional.sigmoid", "enable_grad",
        "get_num_threads", "rand", "random", "isfinite",
    )},
    "torch.random.fork_rng": (0, 4),
    "torch.nn.utils.clip_grad_norm_": (1, 0),
    "torch.utils.tensorboard.SummaryWriter": (1, 1),
    "torch.bfloat16": (1, 3),
    "torch.channels_last": (1, 5),
    "torch.autocast": (1, 10),
    "torch.cuda.is_bf16_supported": (1, 10),
    "torch.compile": (2, 0),
    "torch.nn.functional.scaled_dot_product_attention": (2, 0),
    "torch.utils.flop_counter.FlopCounterMode": (2, 1),
}


def _aliases(tree: ast.AST) -> dict[str, str]:
    """Local names bound to torch modules/objects by the imports of one file."""
    out: dict[str, str] = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                if a.name.split(".")[0] == "torch":
                    out[a.asname or a.name.split(".")[0]] = a.name if a.asname else "torch"
        elif isinstance(n, ast.ImportFrom) and n.module and n.module.split(".")[0] == "torch" and n.level == 0:
            for a in n.names:
                out[a.asname or a.name] = f"{n.module}.{a.name}"
    return out


def torch_names(root: Path = SRC) -> set[str]:
    """Every torch name (a dotted path) the package's sources use."""
    used: set[str] = set()
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        alias = _aliases(tree)
        used.update(v for v in alias.values() if v != "torch")
        for n in ast.walk(tree):
            if not isinstance(n, ast.Attribute):
                continue
            parts, x = [], n
            while isinstance(x, ast.Attribute):
                parts.append(x.attr)
                x = x.value
            if isinstance(x, ast.Name) and x.id in alias:
                used.add(".".join([alias[x.id], *reversed(parts)]))
    return used


def _lower_bound(req: str) -> tuple[int, int]:
    m = re.fullmatch(r"torch>=(\d+)\.(\d+),<3", req.replace(" ", ""))
    assert m, f"torch requirement {req!r} is not a range torch>=X.Y,<3"
    return int(m[1]), int(m[2])


def _torch_reqs() -> dict[str, str]:
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    return {k: r for k, v in extras.items() for r in v if re.match(r"torch\b", r)}


def test_extras_accept_a_torch_range_with_one_lower_bound():
    reqs = _torch_reqs()
    assert {"rl", "test", "ecosystem"} <= set(reqs)
    assert len({_lower_bound(r) for r in reqs.values()}) == 1


def test_code_uses_no_torch_api_newer_than_the_lower_bound():
    low = _lower_bound(_torch_reqs()["rl"])
    used = {n for n in torch_names() if n != "torch"}
    # a chain longer than a known name is an attribute of what that name returns (e.g. torch.cuda.x.y)
    unknown = sorted(n for n in used if not any(n == k or n.startswith(k + ".") for k in SINCE))
    assert not unknown, f"record the torch release that introduced {unknown} in SINCE"
    newest = {n: SINCE[n] for n in used if n in SINCE and SINCE[n] > low}
    assert not newest, f"{newest} are newer than the lower bound torch>={low[0]}.{low[1]}"


def test_installed_torch_is_inside_the_range():
    torch = pytest.importorskip("torch")
    low = _lower_bound(_torch_reqs()["rl"])
    major, minor = (int(p) for p in torch.__version__.split("+")[0].split(".")[:2])
    assert low <= (major, minor) < (3, 0)


def test_ci_installs_the_tested_torch_before_the_project():
    run = (ROOT / ".ci" / "run").read_text()
    pin = run.index('pip install -q "torch==2.13.0"')
    assert pin < run.index('pip install -e ".[test]"')
