"""``hil export``: a trained model as ONNX (dynamic batch), checked against PyTorch."""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export", help="export a trained model to ONNX and check ONNX Runtime against PyTorch",
        description="Copy a model (card + weights) into DIR and write model.onnx beside them "
        "(opset 17, dynamic batch). ONNX Runtime must agree with PyTorch to --tolerance on "
        "random inputs, or the export fails. The card records the ONNX file's SHA-256.",
        epilog="Example: hil export runs/pigcnn-level/model.json --out hil/model/bundled",
    )
    p.add_argument("card", metavar="CARD", help="model card (model.json) of a trained model")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write into")
    p.add_argument("--tolerance", type=float, default=1e-4,
                   help="largest allowed |ONNX - PyTorch| (default: %(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.errors import HilError
    from hil.model.card import read_card, refuse_non_causal
    from hil.model.checkpoint import load_model
    from hil.model.export import export_onnx, onnx_matches_torch

    refuse_non_causal(read_card(args.card), args.card, "hil export")
    model, card = load_model(args.card)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    src = Path(args.card).parent
    if src.resolve() != out.resolve():
        shutil.copyfile(src / card["weights"], out / "model.pt")
    features = card["features"]
    n_scales, n_columns = features["cwt"]["n_scales"], features["n_columns"]
    onnx_path = export_onnx(model, out / "model.onnx", n_scales, n_columns)
    diff = onnx_matches_torch(model, onnx_path, n_scales, n_columns)
    if diff > args.tolerance:
        raise HilError(f"ONNX Runtime differs from PyTorch by {diff:.2e} "
                       f"(> {args.tolerance:g}); not exported")
    card["weights"] = "model.pt"
    card["onnx"] = {"file": onnx_path.name, "opset": 17,
                    "sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
                    "max_abs_diff_vs_torch": diff}
    (out / "model.json").write_text(json.dumps(card, indent=1, default=str) + "\n")
    from hil.model.reference import reference_predictions

    # What the test suite holds the model to: its predictions on a fixed simulated run.
    reference = reference_predictions(out / "model.json")
    (out / "reference.json").write_text(json.dumps(reference) + "\n")
    print(f"exported {out / 'model.onnx'}: ONNX Runtime vs PyTorch max |diff| {diff:.1e}; "
          f"reference predictions on {len(reference['rows'])} samples")
    return 0
