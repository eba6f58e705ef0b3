"""One way for every stage command to get its parameters: a pipeline file, validated whole by
``kinlog.pipeline.config.load_pipeline``, or the stage's defaults, then the command's options."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from kinlog.errors import ParameterError
from kinlog.params.constraints import InvalidParameter


def stage_params(pipeline: Path | None, stage: str, base: Any = None, **overrides: Any) -> tuple[Any, str]:
    """(parameters of ``stage``, pipeline name) from ``pipeline`` or ``base`` (default: the
    stage's defaults), with the options that were given (not None) replaced.

    Raises ParameterError naming the file and key, or the option, when a value is invalid.
    """
    from kinlog.pipeline.config import default_pipeline, load_pipeline
    from kinlog.resources import pipeline_path

    if pipeline is not None and base is not None:
        raise ParameterError(f"--pipeline {pipeline} and a preset were both given; choose one")
    if pipeline is not None:
        pl = load_pipeline(pipeline_path(pipeline))
        params, name = pl.stage_params(stage), pl.name
    else:
        params, name = (base if base is not None else default_pipeline().stage_params(stage)), ""
    given = {k: v for k, v in overrides.items() if v is not None}
    if given:
        try:
            params = dataclasses.replace(params, **given)
        except InvalidParameter as err:  # names the key: fuse.method = 'median': must be one of ...
            raise ParameterError(f"option --{err.key.rsplit('.', 1)[-1].replace('_', '-')}: {err}") from err
        except (TypeError, ValueError) as err:
            raise ParameterError(f"{stage}: {err}") from err
    return params, name
