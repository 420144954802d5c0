"""The worker settings docs/study.md tells users to put on their own cluster are the ones gyrofree uses."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from toolkit.study.run import WORKER_CONFIG

DOC = Path(__file__).resolve().parents[1] / "docs" / "study.md"


def _flatten(tree: dict, prefix: str = "") -> dict:
    out: dict = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_documented_worker_yaml_is_worker_config() -> None:
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("Configure your workers"):]
    block = re.search(r"```yaml\n(.*?)```", section, re.S)
    assert block is not None
    assert _flatten(yaml.safe_load(block.group(1))) == WORKER_CONFIG


def test_worker_config_keeps_the_thread_limits_and_drops_only_the_trim_threshold() -> None:
    import dask
    import distributed  # noqa: F401  (loads distributed's defaults into dask.config)

    with dask.config.set(WORKER_CONFIG):
        env = dask.config.get("distributed.nanny.pre-spawn-environ")
        assert env["MALLOC_TRIM_THRESHOLD_"] is None  # the nanny leaves a None out of the environment
        assert {env[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")} == {1}
        assert dask.config.get("distributed.worker.profile.enabled") is False
