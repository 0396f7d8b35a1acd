"""Evaluations of a trained policy: the engines (`engine`), the paper's experiments and their registry
(`experiments`), and what they write (`reporting`). The names below are the package's public ones."""

from hopper_mjx.conditions import Conditions
from hopper_mjx.evaluate.engine import (
    CONTROLLERS,
    ENGINES,
    AnyEvaluator,
    Controller,
    Evaluator,
    build_evaluator,
)
from hopper_mjx.evaluate.experiments import (
    EXPERIMENTS,
    HEIGHTS_M,
    HOLDS,
    LONG_HORIZON_STEPS,
    LONG_RECORD_S,
    SCALES,
    Experiment,
    frames_experiment,
    frequency_experiment,
    heights_experiment,
    long_experiment,
    parameters_experiment,
    perturbation_experiment,
    push_experiment,
    run_experiment,
    sensors_experiment,
    strip_indices,
)
from hopper_mjx.evaluate.reporting import breaking_points, reached, summarise, wilson_interval

__all__ = [
    "CONTROLLERS",
    "ENGINES",
    "EXPERIMENTS",
    "HEIGHTS_M",
    "HOLDS",
    "LONG_HORIZON_STEPS",
    "LONG_RECORD_S",
    "SCALES",
    "AnyEvaluator",
    "Conditions",
    "Controller",
    "Evaluator",
    "Experiment",
    "breaking_points",
    "build_evaluator",
    "frames_experiment",
    "frequency_experiment",
    "heights_experiment",
    "long_experiment",
    "parameters_experiment",
    "perturbation_experiment",
    "push_experiment",
    "reached",
    "run_experiment",
    "sensors_experiment",
    "strip_indices",
    "summarise",
    "wilson_interval",
]
