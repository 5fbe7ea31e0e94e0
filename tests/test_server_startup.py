"""Start-up: the commands that need no model (``--help``, ``info``, ``convert``, ``render`` of a BVH) never import
torch, the numpy paths that makes possible agree with the torch ones, and ``kinetween bench``'s start-up and
server figures (bench_server.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from kinetween import bench_server
from kinetween.data import rotations as R

CLIP = bench_server.CLIP


@pytest.mark.parametrize("argv", [["--help"], ["info", CLIP], ["info", CLIP, "--json"], ["inbetween", "--help"],
                                  ["convert", CLIP, "out.bvh", "--fps", "15"], ["convert", CLIP, "out.glb"],
                                  ["render", CLIP, "--out", "out.png", "--panels", "2"],
                                  ["render", CLIP, "--out", "out.png", "--panels", "2", "--highlight", "0,10"],
                                  ["blender-addon", "--out", "addon.zip"]],
                         ids=["help", "info", "info-json", "inbetween-help", "convert-bvh", "convert-glb", "render",
                              "render-highlight", "blender-addon"])
def test_commands_without_a_model_do_not_import_torch(argv, tmp_path):
    proc = subprocess.run(bench_server._command(argv), capture_output=True, text=True, cwd=tmp_path,
                          env=bench_server._env(), timeout=120)
    assert proc.returncode == 0, proc.stderr
    # `inbetween --help` shows the sampler defaults, which are the library's: kinetween.config has them without torch.
    assert bench_server._torch_imported(proc.stderr) is False
    if argv[0] == "inbetween":
        text = " ".join(proc.stdout.split())
        assert "--sampler {ddpm,paper,ddim,dpmsolver}" in text and "diffusion steps) (default: 5)" in text


def test_python_api_imports_without_torch_and_loads_it_on_use():
    """Importing kinetween and its config, and making a SampleConfig, import no torch; generating does."""
    code = ("import sys, kinetween as kt, kinetween.config\nassert 'torch' not in sys.modules\n"
            "clip = kt.load_bvh(sys.argv[1])\nkt.save_bvh(clip, sys.argv[2])\ncfg = kt.SampleConfig()\n"
            "assert kt.SampleConfig.from_options(num_inference_steps=0).num_inference_steps is None\n"
            "assert 'torch' not in sys.modules and cfg.sampler == 'ddim' and kt.SampleConfig is "
            "kinetween.config.SampleConfig\nfrom kinetween.api import SampleConfig, inbetween\n"
            "[out] = kt.inbetween_clip(kt.load_model(), clip, [0, 20], method='interpolation')\n"
            "assert 'torch' in sys.modules and out.num_frames == 21\n")
    proc = subprocess.run([sys.executable, "-c", code, str(CLIP), "/dev/null"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    import kinetween

    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        kinetween.nothing  # noqa: B018


def test_numpy_rotation_paths_are_the_torch_ones():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for order in R.EULER_ORDERS:
        gimbal = rng.uniform(-180, 180, size=(200, 3))
        gimbal[:100, 1], gimbal[100:, 1] = 90.0, -90.0
        quats = np.concatenate([q, R.euler_to_quat(gimbal, order), [[0, 0, 0, 1.0]]])
        ours = R.quat_to_euler(quats, order)
        assert ours.dtype == np.float64
        assert np.abs(ours - R.quat_to_euler(torch.as_tensor(quats), order).numpy()).max() < 1e-9, order
        back = R.euler_to_quat(ours, order)
        assert np.minimum(np.abs(back - quats).max(1), np.abs(back + quats).max(1)).max() < 1e-12, order
    assert np.abs(R.quat_to_rotmat(q) - R.quat_to_rotmat(torch.as_tensor(q)).numpy()).max() < 1e-15
    seq = rng.normal(size=(40, 5, 4))
    for dim in (0, 1):
        assert np.array_equal(R.quat_fix_sign_flips(seq, dim=dim),
                              R.quat_fix_sign_flips(torch.as_tensor(seq), dim=dim).numpy())
    assert not R.is_tensor(q) and R.is_tensor(torch.as_tensor(q))


def test_bench_startup_and_server_figures(tmp_path, one_thread):
    figures = {"help": bench_server.time_command(["--help"], 1, tmp_path),
               "info": bench_server.time_command(["info", CLIP], 1, tmp_path)}
    for r in figures.values():
        assert r["runs"] == 1 and 0 < r["best"] <= r["median"] < 30 and r["torch_imported"] is False
    server = bench_server.server_speed(requests=3, clients=(1, 3))
    assert server["requests"] == 3 and 0 < server["generate_s"] < server["round_trip_s"] < 30
    assert [t["clients"] for t in server["throughput"]] == [1, 3]
    assert all(t["all_answered"] and t["per_second"] > 0 and t["requests"] == max(3, 2 * t["clients"])
               for t in server["throughput"])
    lines = bench_server.format_lines({"server": server, "startup": dict(
        figures, convert=figures["info"], inbetween=dict(figures["info"], torch_imported=True),
        serve={"ready_s": 1.0, "first_answer_s": 1.5, "runs": 1, "torch_imported": True})})
    text = "\n".join(lines)
    assert "help " in text and "inbetween" in text and "(imports torch)" in text and "round trip" in text
