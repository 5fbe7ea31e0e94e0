"""Copy a trained checkpoint into the package as the shipped model: fp16 safetensors, config, a model card and
checksums (SHA256SUMS over every file, which ``kinetween.api.load_model()`` verifies before it loads the shipped
model; the source checkpoint is verified against its own SHA256SUMS when it has them).

    python scripts/ship_model.py runs/small/best --eval runs/eval/test.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kinetween.api import SHIPPED_MODEL
from kinetween.config import config_from_json
from kinetween.training.checkpoint import load_ema, load_model, read_config, save_checkpoint
from kinetween.training.checksums import write_sums

ATTRIBUTION = ("Bandai Namco Research Motion Dataset, (c) 2022 Bandai Namco Research Inc., licensed under CC BY-NC 4.0, "
               "https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset")


def _steps_lines(info: dict, cfg, chosen_on: str) -> list[str]:
    """The card's lines on the steps and the selection: of the run's ``best/``, or of each ingredient of a soup."""
    if "soup" not in info:
        return [f"- steps: {info['step']} (global batch {cfg.train.batch_size}, {info.get('world_size', 1)} "
                f"processes), training time {info['train_seconds'] / 60:.0f} min on 2 CPU cores",
                f"- best/ chosen on: {cfg.train.select_on} (validation; {chosen_on}) = {info['best_val']:.4f}"]
    parts = ", ".join(f"`{p['path']}` (step {p['step']}, its run's validation score {p['best_val']:.4f})"
                      for p in info["soup"])
    return [f"- averaged: the mean of the EMA weights of {len(info['soup'])} fine-tuning runs' `best/` "
            f"(`scripts/average_checkpoints.py`): {parts}; their training time together "
            f"{info['train_seconds'] / 60:.0f} min on 2 CPU cores (global batch {cfg.train.batch_size}, "
            f"{info.get('world_size', 1)} processes)",
            f"- validation score of the average ({chosen_on}) = {info['best_val']:.4f}"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--eval", help="evaluate --json output of the test split, quoted in the model card")
    ap.add_argument("--out", default=str(SHIPPED_MODEL))
    ap.add_argument("--notes", help="a Markdown file appended to the model card as its Notes section")
    ap.add_argument("--also-trained-on", action="append", default=[], metavar="SOURCE",
                    help="another data source of the training (its name, licence and acknowledgement, as its "
                         "provider asks), one line of the card each; repeatable")
    ap.add_argument("--data-command", default="kinetween prepare ../shared/data/bandai_namco --out datasets/bandai15",
                    help="the prepare command of the checkpoint's training data, quoted in the card")
    args = ap.parse_args()
    src, out = Path(args.checkpoint), Path(args.out)
    meta = read_config(src)
    cfg = config_from_json(meta["config"])
    save_checkpoint(out, config=cfg, data=meta["data"], ema_state=load_ema(src, cfg), info=meta["info"], half=True)
    chosen_on = ("mean LaFAN1 L2P ratio to interpolation + pop penalty" if cfg.train.select_on == "benchmark"
                 else "the mixture loss")
    card = [f"# kinetween shipped model ({meta['info'].get('parameters', 0) / 1e6:.2f} M parameters)", "",
            "**Licence: CC BY-NC 4.0 (non-commercial).** Trained on the Bandai Namco Research Motion Dataset.",
            f"Attribution: \"{ATTRIBUTION}\".", "",
            *(line for a in args.also_trained_on for line in (f"Also trained on: {a}", "")),
            "## Training", "",
            f"- config: `small` preset, as saved in `config.json` (model {json.dumps(meta['config']['model'])})",
            *_steps_lines(meta["info"], cfg, chosen_on),
            f"- data: `{args.data_command}` (data hash "
            f"{meta['data'].get('data_hash')})", "- weights: fp16 safetensors of the EMA weights", ""]
    if args.eval:
        res = json.loads(Path(args.eval).read_text())
        card += ["## Test-split benchmark (LaFAN1 protocol at 15 fps, L2P)", "",
                 "| method | 5 | 15 | 30 |", "|---|---|---|---|"]
        for method, row in res["inbetweening"].items():
            card.append(f"| {method} | " + " | ".join(f"{row[k]['l2p']:.3f}" for k in ("5", "15", "30")) + " |")
        card += ["", f"Command: `kinetween evaluate --data datasets/bandai15 --json ...` "
                     f"(sampler {res['config']['sampler']}, {res['config']['num_inference_steps']} steps, "
                     f"noise scale {res['config'].get('noise_scale', 1.0)}, "
                     f"{res['config']['samples']} samples)", ""]
    if args.notes:
        card += ["## Notes", "", Path(args.notes).read_text().strip(), ""]
    (out / "MODEL_CARD.md").write_text("\n".join(card))
    write_sums(out)  # every file (the card too), in `sha256sum -c` format
    load_model(out, require_checksums=True)  # what users will load: verified, and loadable
    print(f"shipped {src} -> {out} ({sum(p.stat().st_size for p in out.iterdir()) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
