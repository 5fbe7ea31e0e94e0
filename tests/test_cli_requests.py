"""One path from every entry point: the defaults in ``kinetween.config``, errors that carry their parameter (named
as the flag by the CLI), the one frame-list parser, the request the CLI, ``--jobs`` and the server all build."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from kinetween import config
from kinetween.cli import FLAGS, main
from kinetween.config import MAX_OUTPUT_FRAMES, SampleConfig
from kinetween.diffusion.keyframes import frame_list, parse_frame_spec
from kinetween.errors import BVHError, ConfigError, KeyframeError, KinetweenError
from kinetween.fileio import MAX_DEPTH

CLIP = Path(__file__).resolve().parent.parent / "src" / "kinetween" / "assets" / "clips" / \
    "dataset-1_walk_happy_002.bvh"


def test_config_imports_no_torch_and_names_what_the_torch_modules_define():
    code = "import sys, kinetween.config, kinetween.cli, kinetween.jobs\nassert 'torch' not in sys.modules\n"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
    from kinetween.diffusion.samplers import SAMPLERS
    from kinetween.sampling.baselines import BASELINES

    assert tuple(SAMPLERS) == config.SAMPLER_NAMES and config.METHODS == ("model", *BASELINES)


def test_from_options_takes_the_defaults_and_names_a_bad_option():
    assert SampleConfig.from_options() == SampleConfig()
    assert SampleConfig.from_options(num_inference_steps=0).num_inference_steps is None
    assert SampleConfig.from_options(num_inference_steps=7, eta=0.5, noise_scale=1).eta == 0.5
    with pytest.raises(ConfigError, match="num_inference_steps: must be from 0 to 10000") as err:
        SampleConfig.from_options(num_inference_steps=-1)
    assert err.value.param == "num_inference_steps"
    with pytest.raises(ConfigError, match="eta: 0.5 has no meaning") as err:
        SampleConfig.from_options(sampler="ddpm", eta=0.5)
    assert err.value.named(FLAGS).startswith("--eta: 0.5 has no meaning")
    with pytest.raises(ConfigError, match="seed: must be an integer"):
        config.check_seed(-1)


def test_an_error_is_renamed_by_its_parameter_only():
    assert KeyframeError("num_samples: 3 is too many", param="num_samples").named(FLAGS) == "--samples: 3 is too many"
    assert KeyframeError("joints: frame 4: unknown", param="joints: frame 4").named(FLAGS) == "--joints: frame 4: unknown"
    assert KinetweenError("a.bvh: path_from: no", param="a.bvh: path_from").named(FLAGS) == "a.bvh: --path-from: no"
    plain = BVHError("x.bvh", 3, "joints nested more than 4096 deep")
    assert plain.named(FLAGS) == str(plain) == "x.bvh:3: joints nested more than 4096 deep"


def test_a_bvh_message_naming_joints_is_not_made_a_flag(tmp_path, capsys):
    depth = MAX_DEPTH + 2
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation "
             "Xrotation Yrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth + ["MOTION", "Frames: 1", "Frame Time: 0.1",
                                                                       " ".join(["0"] * (6 + 3 * (depth - 1)))]
    (tmp_path / "deep.bvh").write_text("\n".join(lines) + "\n")
    assert main(["info", str(tmp_path / "deep.bvh")]) == 1
    err = capsys.readouterr().err.strip()
    assert "nested more than" in err and "--joints" not in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("argv,needle", [
    (["--clip", str(CLIP)], "inbetween: --clip needs --keyframes"),
    (["--poses", str(CLIP)], "inbetween: --poses needs --at"),
])
def test_a_missing_frame_list_is_one_line_naming_the_flag(tmp_path, capsys, argv, needle):
    assert main(["inbetween", *argv, "--out", str(tmp_path / "o.bvh")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"kinetween: error: {needle}") and len(err.splitlines()) == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_one_frame_list_parser():
    assert parse_frame_spec("0-3, 9") == [0, 1, 2, 3, 9] and frame_list([4, 2], "at") == [4, 2]
    assert frame_list("5", "at") == [5]
    for text, needle in (("5-3", "cannot read '5-3'"), ("x", "cannot read 'x'"), ("", "is empty"),
                         (f"0-{MAX_OUTPUT_FRAMES}", f"frame {MAX_OUTPUT_FRAMES} is outside"),
                         ("0-9999,0-9999", "more than")):
        with pytest.raises(KeyframeError, match=needle) as err:
            parse_frame_spec(text, "at")
        assert err.value.param == "at" and str(err.value).startswith("at: ")
    for value, needle in (([], "no key frame"), ([3, -1], "frame -1 is outside"), ([True], "expected a frame list")):
        with pytest.raises(KeyframeError, match=needle):
            frame_list(value, "pose_frames")


def test_a_job_becomes_the_request_the_flags_make(tmp_path):
    from kinetween.jobs import job_request, read_jobs
    from kinetween.request import InbetweenRequest

    (tmp_path / "jobs.json").write_text(json.dumps([{"clip": str(CLIP), "keyframes": "0-9,40", "out": "a.bvh",
                                                     "seed": 4}, {"poses": str(CLIP), "at": [0, 5], "out": "b.bvh"}]))
    cfg = SampleConfig.from_options(num_inference_steps=3)
    a, b = [job_request(j, number=i, length=50, seed=1, config=cfg) for i, j in
            enumerate(read_jobs(tmp_path / "jobs.json"), start=1)]
    assert a == InbetweenRequest(clip=str(CLIP), keyframes="0-9,40", length=50, seed=4, config=cfg, out="a.bvh",
                                 label="job 1")
    assert a.frames() == [*range(10), 40] and b.frames() == [0, 5] and (b.seed, b.label) == (1, "job 2")
    assert [p.name for p in a.outputs((".gif",))] == ["a.bvh", "a.gif"]
    assert [p.name for p in InbetweenRequest(out="o.glb", num_samples=2).outputs()] == ["o_0.glb", "o_1.glb"]
    with pytest.raises(KeyframeError, match="keyframes: a clip needs keyframes"):
        InbetweenRequest(clip=str(CLIP)).frames()


def test_the_blender_addon_defaults_are_the_config_ones():
    """The add-on runs in Blender without kinetween, so its property defaults are literals: they must be config's."""
    import ast

    from kinetween.assets import BLENDER_ADDON

    source = BLENDER_ADDON / "__init__.py"
    defaults = {}
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.AnnAssign) and isinstance(node.annotation, ast.Call):
            for kw in node.annotation.keywords:
                if kw.arg == "default" and isinstance(kw.value, ast.Constant):
                    defaults[node.target.id] = kw.value.value
    assert defaults["steps"] == SampleConfig().num_inference_steps
    assert defaults["variety"] == SampleConfig().noise_scale
