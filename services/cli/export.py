"""`crar export`: a policy and its risk predictor as ONNX files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def export_cmd(
    onnx: Annotated[Path, typer.Option("--onnx", help="write policy.onnx, risk_predictor.onnx, constants.json here")],
    checkpoint: Annotated[str, typer.Option(help="a checkpoint, run dir or shipped model")] = "models/crar",
) -> None:
    """The policy and risk predictor as ONNX files for robots that run onnxruntime (README)."""
    # lazy: crar_common.export (torch; onnx is optional), adds 1.5 s to crar --help (measured)
    from crar_common.export import export_onnx

    try:
        files = export_onnx(checkpoint, onnx)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--checkpoint") from e
    for f in files.values():
        typer.echo(f"wrote {f}")
