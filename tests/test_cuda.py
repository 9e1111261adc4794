"""The identification on CUDA gives the CPU's answer (runs only where a GPU is present)."""
import pytest
import torch

from lsindy_torch.runs.pipeline import identify

from helpers import run_config

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


@cuda
@pytest.mark.parametrize("formulation", ["weak", "strong"])
def test_double_pendulum_on_cuda_matches_cpu(formulation):
    reg = {"formulation": formulation}
    cpu = identify(run_config("double_pendulum", regression=reg))
    gpu = identify({**run_config("double_pendulum", regression=reg), "device": "cuda"})
    assert gpu.fit.model.lagrangian_terms() == pytest.approx(cpu.fit.model.lagrangian_terms(),
                                                             rel=1e-8)
    assert gpu.fit.model.dissipation_terms() == pytest.approx(
        cpu.fit.model.dissipation_terms(), rel=1e-8)


@cuda
def test_output_error_refinement_on_cuda_matches_cpu():
    cfg = run_config("single_pendulum", noise={"sigma": 0.02, "on": "q"},
                     output_error={"enabled": True, "swaps": True}, uncertainty={"bootstrap": 0})
    cpu = identify(cfg)
    gpu = identify({**cfg, "device": "cuda"})
    assert gpu.fit.output_error["applied"]
    assert gpu.fit.model.lagrangian_terms() == pytest.approx(cpu.fit.model.lagrangian_terms(),
                                                             rel=1e-6)
