"""TensorBoard logging: a real tiny fit logged through the callback, read back from the event
files."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from tensorboard.plugins.hparams import plugin_data_pb2  # noqa: E402

from lsindy_torch.identification.fit import fit  # noqa: E402
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary  # noqa: E402
from lsindy_torch.regression.hygiene import clean_library  # noqa: E402
from lsindy_torch.runs.metrics import express_in_library  # noqa: E402
from lsindy_torch.data.simulate import simulate  # noqa: E402
from lsindy_torch.systems import make_system  # noqa: E402
from lsindy_torch.runs.tensorboard_logger import (TensorBoardLogger, make_logger,  # noqa: E402
                                             sanitize_tag)

ALL = {"compressedHistograms": 0, "images": 0, "audio": 0, "scalars": 0, "histograms": 0,
       "tensors": 0}


def _read(log_dir):
    ea = EventAccumulator(str(log_dir), size_guidance=ALL)
    ea.Reload()
    return ea


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """One fit of the single pendulum (3 trajectories × 2 s), logged by two loggers at once
    (every=1 and every=10), then the model, a figure, a PNG file and hparams."""
    root = tmp_path_factory.mktemp("tb")
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=3, duration=2.0, seed=0)
    lib = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates)
    lib, ray, _ = clean_library(lib, ray)
    truth = express_in_library(system.lagrangian, system.dissipation, lib, ray, system.angles)
    dense = TensorBoardLogger(root / "dense", every=1)
    with TensorBoardLogger(root / "run", every=10) as logger:
        def both(phase, info):
            dense(phase, info)
            logger(phase, info)

        result = fit(data, lib, ray, known={"theta_dot**2": truth.lagrangian["theta_dot**2"]},
                     callback=both)
        logger.log_model(result.model)
        fig, ax = plt.subplots(figsize=(2, 1.5), dpi=50)
        ax.plot([0, 1, 2], [0, 1, 0])
        logger.log_figure("rollout", fig)
        png = root / "fig.png"
        fig.savefig(png)
        plt.close(fig)
        logger.log_figure("rollout_png", png, step=1)
        hp, mt = logger.log_hparams(
            {"system": {"name": "single_pendulum"}, "noise": {"sigma": 0.0}, "seed": 0,
             "library": {"rayleigh": {"powers": [0, 1, 2, 3]}, "total_order": None}},
            {"max_rel_coef_error": 1e-12, "true_positives": 3, "exact_support": True,
             "name": "dropped"})
    dense.close()
    return {"root": root, "logger": logger, "dense": dense, "truth": truth, "result": result,
            "hp": hp, "mt": mt}


def test_sanitize_tag():
    assert sanitize_tag("theta_dot**2*cos(theta)") == "theta_dot^2·cos(theta)"
    assert sanitize_tag("theta_dot**2/2") == "theta_dot^2÷2"
    assert sanitize_tag("Abs(theta1_dot - theta2_dot)") == "Abs(theta1_dot-theta2_dot)"


def test_scalar_tags(logged):
    ea = _read(logged["root"] / "run")
    scalars = set(ea.Tags()["scalars"])
    for tag in ("data_loss", "penalty", "objective", "active_terms", "lambda", "step_size"):
        assert f"phase1/{tag}" in scalars
    for tag in ("data_loss", "active_terms", "bic", "lambda"):
        assert f"phase2/{tag}" in scalars
    truth = {**logged["truth"].lagrangian, **logged["truth"].dissipation}
    assert set(truth) == {"theta_dot**2", "cos(theta)", "theta_dot**2/2"}
    for name in truth:
        assert f"coef/{sanitize_tag(name)}" in scalars
        assert f"refit_coef/{sanitize_tag(name)}" in scalars
    # every term of the (cleaned) library has a curve, known terms included
    names = logged["result"].model.lagrangian_names + logged["result"].model.dissipation_names
    assert {f"coef/{sanitize_tag(n)}" for n in names} <= scalars
    # the anchor is constant; the refit of the chosen candidate has the true coefficients
    anchor = [e.value for e in ea.Scalars("coef/theta_dot^2")]
    assert max(anchor) == min(anchor) == pytest.approx(0.5)
    refit = ea.Scalars("refit_coef/cos(theta)")
    assert any(abs(e.value - 9.81) < 1e-2 for e in refit)  # weak-form quadrature error
    assert [e.step for e in ea.Scalars("phase2/bic")] == list(range(len(refit)))
    assert len(refit) == len(logged["result"].candidates)
    assert {f"metrics/{k}" for k in ("max_rel_coef_error", "true_positives", "exact_support")} \
        <= scalars
    assert ea.Scalars("metrics/true_positives")[-1].value == 3


def test_every_changes_logged_steps(logged):
    dense, sparse = logged["dense"], logged["logger"]
    assert dense.step1 == sparse.step1 > 20
    steps_dense = [e.step for e in _read(logged["root"] / "dense").Scalars("phase1/data_loss")]
    steps_sparse = [e.step for e in _read(logged["root"] / "run").Scalars("phase1/data_loss")]
    assert steps_dense == list(range(1, dense.step1 + 1)) and dense.logged_phase1 == dense.step1
    assert len(steps_sparse) == sparse.logged_phase1 < len(steps_dense)
    assert steps_sparse == sorted(set(steps_sparse))  # monotone, continuous across the λ path
    # each λ's first and last iterations are logged: λ changes only between logged steps
    lam_dense = {e.step: e.value for e in _read(logged["root"] / "dense").Scalars("phase1/lambda")}
    boundaries = {s for s in lam_dense if s + 1 in lam_dense and lam_dense[s + 1] != lam_dense[s]}
    assert boundaries and all(s in steps_sparse and s + 1 in steps_sparse for s in boundaries)
    assert set(range(10, sparse.step1 + 1, 10)) <= set(steps_sparse)


def test_text_image_hparams(logged):
    ea = _read(logged["root"] / "run")
    text = ea.PluginTagToContent("text")
    assert {"model/lagrangian/text_summary", "model/dissipation/text_summary"} <= set(text)
    lagrangian = ea.Tensors("model/lagrangian/text_summary")[0].tensor_proto.string_val[0].decode()
    assert "cos(theta)" in lagrangian and "```latex" in lagrangian and "9.81" in lagrangian
    assert {"rollout", "rollout_png"} <= set(ea.Tags()["images"])
    img = ea.Images("rollout")[0]
    assert (img.width, img.height) == (100, 75)
    assert ea.Images("rollout_png")[0].step == 1

    hp = ea.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info",
            "_hparams_/session_end_info"} <= set(hp)
    start = plugin_data_pb2.HParamsPluginData.FromString(hp["_hparams_/session_start_info"])
    values = start.session_start_info.hparams
    assert values["system.name"].string_value == "single_pendulum"
    assert values["noise.sigma"].number_value == 0.0 and values["seed"].number_value == 0
    assert values["library.rayleigh.powers"].string_value == "[0, 1, 2, 3]"
    assert "library.total_order" not in values  # None is dropped
    experiment = plugin_data_pb2.HParamsPluginData.FromString(hp["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in experiment.metric_infos} == {
        "metrics/max_rel_coef_error", "metrics/true_positives", "metrics/exact_support"}
    assert logged["mt"]["metrics/exact_support"] == 1.0 and "metrics/name" not in logged["mt"]


def test_one_run_directory(logged):
    """Everything lands in the run's own directory: no sub-run for the hparams."""
    run = logged["root"] / "run"
    entries = list(run.iterdir())
    assert all(p.is_file() and p.name.startswith("events.out.tfevents") for p in entries)
    assert len(entries) == 1


def test_make_logger(tmp_path):
    assert make_logger(None, tmp_path) is None
    assert make_logger({"name": "none"}, tmp_path) is None
    with make_logger({"name": "tensorboard", "every": 5, "coefficients": False, "subdir": "tb"},
                     tmp_path) as logger:
        assert logger.log_dir == tmp_path / "tb" and logger.every == 5
        logger(1, {"iteration": 1, "lam": 1.0, "lr": 0.1, "data_loss": 1.0, "penalty": 0.5,
                   "objective": 1.5, "active": 2, "coefficients": None, "names": []})
    tags = set(_read(tmp_path / "tb").Tags()["scalars"])
    assert "phase1/data_loss" in tags and not any(t.startswith("coef/") for t in tags)
    with pytest.raises(ValueError, match="logger.name"):
        make_logger({"name": "wandb"}, tmp_path)
    with pytest.raises(ValueError, match="unknown logger option"):
        make_logger({"name": "tensorboard", "evry": 3}, tmp_path)
