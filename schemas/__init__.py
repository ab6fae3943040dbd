"""Wire models of the train trajectory advisory service (pydantic v2)."""

from schemas.line import (
    Curve,
    Gradient,
    Line,
    RailCondition,
    RailConditionSpan,
    SpeedLimit,
    Timetable,
)
from schemas.plan import (
    Accuracy,
    Advice,
    Check,
    MinimumTimeResponse,
    ModeBounds,
    ModelKind,
    PlanOptions,
    PlanRequest,
    PlanResponse,
    PlanStatus,
    Regime,
    WheelsetForm,
)
from schemas.train import TRAIN_PRESETS, CurvePoint, PowerHyperbola, TrainPreset, TrainSpec

__all__ = [
    "TRAIN_PRESETS",
    "Accuracy",
    "Advice",
    "Check",
    "Curve",
    "CurvePoint",
    "Gradient",
    "Line",
    "MinimumTimeResponse",
    "ModeBounds",
    "ModelKind",
    "PlanOptions",
    "PlanRequest",
    "PlanResponse",
    "PlanStatus",
    "PowerHyperbola",
    "RailCondition",
    "RailConditionSpan",
    "Regime",
    "SpeedLimit",
    "Timetable",
    "TrainPreset",
    "TrainSpec",
    "WheelsetForm",
]
