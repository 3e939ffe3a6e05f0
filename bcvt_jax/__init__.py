"""bcvt-jax: a differentiable simulator and design optimizer for the Beale CVT.

Importing the package does two things beyond defining names, both for
correctness: it turns on float64 in JAX (``jax_enable_x64``; the smoothed
clutch spans ten orders of magnitude, and gradient checks need double
precision), and it sets ``EQX_ON_ERROR=nan`` unless the user set it (equinox
runtime checks then give NaN rather than a host callback, so compiled
programs can be kept on disk; every public function checks its results and
raises itself). matplotlib and the command line load only when a figure or a
command asks for them.
"""

import importlib.metadata as _metadata
import os as _os

_os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)

from ._compare import CompareWarning as CompareWarning  # noqa: E402
from ._compare import Comparison as Comparison  # noqa: E402
from ._compare import compare as compare  # noqa: E402
from ._continuation import Bifurcation as Bifurcation  # noqa: E402
from ._continuation import Branch as Branch  # noqa: E402
from ._continuation import Continuation as Continuation  # noqa: E402
from ._continuation import continue_orbits as continue_orbits  # noqa: E402
from ._errors import RESULTS as RESULTS  # noqa: E402
from ._errors import BcvtError as BcvtError  # noqa: E402
from ._errors import BcvtWarning as BcvtWarning  # noqa: E402
from ._errors import FitError as FitError  # noqa: E402
from ._errors import FitWarning as FitWarning  # noqa: E402
from ._errors import LinkageError as LinkageError  # noqa: E402
from ._errors import LogFormatError as LogFormatError  # noqa: E402
from ._errors import ParameterError as ParameterError  # noqa: E402
from ._errors import SolverError as SolverError  # noqa: E402
from ._io import atomic_write as atomic_write  # noqa: E402
from ._io import write_csv as write_csv  # noqa: E402
from ._model.dynamics import Drive as Drive  # noqa: E402
from ._model.dynamics import housing_resonances as housing_resonances  # noqa: E402
from ._model.kinematics import Extremes as Extremes  # noqa: E402
from ._model.kinematics import FourBar as FourBar  # noqa: E402
from ._model.kinematics import coupler_angle as coupler_angle  # noqa: E402
from ._model.kinematics import fourbar as fourbar  # noqa: E402
from ._model.kinematics import grashof_class as grashof_class  # noqa: E402
from ._model.kinematics import joint_positions as joint_positions  # noqa: E402
from ._model.kinematics import loop_closure_residual as loop_closure_residual  # noqa: E402
from ._model.kinematics import mean_positive_k24 as mean_positive_k24  # noqa: E402
from ._model.kinematics import rocker_angle as rocker_angle  # noqa: E402
from ._model.kinematics import rocker_extremes as rocker_extremes  # noqa: E402
from ._model.kinematics import singular_crank_angles as singular_crank_angles  # noqa: E402
from ._model.params import PARAMETER_NAMES as PARAMETER_NAMES  # noqa: E402
from ._model.params import Params as Params  # noqa: E402
from ._model.params import check_linkage as check_linkage  # noqa: E402
from ._model.params import load_params as load_params  # noqa: E402
from ._model.params import params_from_dict as params_from_dict  # noqa: E402
from ._model.params import read_parameter_file as read_parameter_file  # noqa: E402
from ._model.params import save_params as save_params  # noqa: E402
from ._model.params import validate as validate  # noqa: E402
from ._model.pseudostatic import engagement_crank_angle as engagement_crank_angle  # noqa: E402
from ._model.pseudostatic import input_torque as input_torque  # noqa: E402
from ._model.pseudostatic import mechanical_advantage as mechanical_advantage  # noqa: E402
from ._model.pseudostatic import pseudostatic_speed_ratio as pseudostatic_speed_ratio  # noqa: E402
from ._model.pseudostatic import torque_demand as torque_demand  # noqa: E402
from ._model.spring import beam_stress as beam_stress  # noqa: E402
from ._model.spring import spring_deflection as spring_deflection  # noqa: E402
from ._model.spring import spring_torque as spring_torque  # noqa: E402
from ._optimise.design import Constraints as Constraints  # noqa: E402
from ._optimise.design import DesignResult as DesignResult  # noqa: E402
from ._optimise.design import Target as Target  # noqa: E402
from ._optimise.design import constraint_margins as constraint_margins  # noqa: E402
from ._optimise.design import design as design  # noqa: E402
from ._optimise.design import model_speed_ratio as model_speed_ratio  # noqa: E402
from ._optimise.design import read_target as read_target  # noqa: E402
from ._optimise.identify import FitResult as FitResult  # noqa: E402
from ._optimise.identify import LogData as LogData  # noqa: E402
from ._optimise.identify import fit as fit  # noqa: E402
from ._optimise.identify import prepare_logs as prepare_logs  # noqa: E402
from ._optimise.objectives import OBJECTIVES as OBJECTIVES  # noqa: E402
from ._optimise.objectives import Cycles as Cycles  # noqa: E402
from ._optimise.objectives import improve as improve  # noqa: E402
from ._optimise.objectives import objective_values as objective_values  # noqa: E402
from ._optimise.objectives import pareto_front as pareto_front  # noqa: E402
from ._optimise.objectives import settled_cycles as settled_cycles  # noqa: E402
from ._rig.process import ProcessedLog as ProcessedLog  # noqa: E402
from ._rig.process import process_traces as process_traces  # noqa: E402
from ._rig.process import read_log as read_log  # noqa: E402
from ._rig.process import write_processed as write_processed  # noqa: E402
from ._rig.read import CalibrationWarning as CalibrationWarning  # noqa: E402
from ._rig.read import RawTraces as RawTraces  # noqa: E402
from ._rig.read import RigCalibration as RigCalibration  # noqa: E402
from ._rig.read import RigLogWarning as RigLogWarning  # noqa: E402
from ._rig.read import decode_raw as decode_raw  # noqa: E402
from ._rig.read import load_rig as load_rig  # noqa: E402
from ._rig.read import read_raw as read_raw  # noqa: E402
from ._rig.read import rig_calibration as rig_calibration  # noqa: E402
from ._rig.synth import FORCE_SNR_DB as FORCE_SNR_DB  # noqa: E402
from ._rig.synth import SEED_RATE as SEED_RATE  # noqa: E402
from ._rig.synth import TORQUE_SNR_DB as TORQUE_SNR_DB  # noqa: E402
from ._rig.synth import Traces as Traces  # noqa: E402
from ._rig.synth import make_traces as make_traces  # noqa: E402
from ._rig.synth import raw_from_traces as raw_from_traces  # noqa: E402
from ._rig.synth import rigid_traces as rigid_traces  # noqa: E402
from ._rig.synth import write_raw as write_raw  # noqa: E402
from ._simulate import Orbit as Orbit  # noqa: E402
from ._simulate import Simulation as Simulation  # noqa: E402
from ._simulate import Trace as Trace  # noqa: E402
from ._simulate import periodic_state as periodic_state  # noqa: E402
from ._simulate import run_trace as run_trace  # noqa: E402
from ._simulate import simulate as simulate  # noqa: E402
from ._simulate import steady_speed_ratio as steady_speed_ratio  # noqa: E402
from ._simulate import steady_trace as steady_trace  # noqa: E402
from ._solve.solve import Options as Options  # noqa: E402
from ._sweep import DesignGrid as DesignGrid  # noqa: E402
from ._sweep import SweepResult as SweepResult  # noqa: E402
from ._sweep import device_mesh as device_mesh  # noqa: E402
from ._sweep import grid_designs as grid_designs  # noqa: E402
from ._sweep import init_distributed as init_distributed  # noqa: E402
from ._sweep import read_designs as read_designs  # noqa: E402
from ._sweep import stack_params as stack_params  # noqa: E402
from ._sweep import sweep as sweep  # noqa: E402

_PLOTS = (
    "compare_figure",
    "continuation_figure",
    "design_figure",
    "draw_linkage",
    "fit_figure",
    "kinematics_figure",
    "motor_figure",
    "pareto_figure",
    "plot_cycles",
    "pseudostatic_figure",
    "save_figure",
    "simulate_figure",
    "sweep_figure",
    "trace_figure",
)


def __getattr__(name: str):
    """Figures come from :mod:`bcvt_jax._plots`, imported (with matplotlib) on first use."""
    if name in _PLOTS:
        from . import _plots

        return getattr(_plots, name)
    raise AttributeError(f"module 'bcvt_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PLOTS))


try:
    __version__ = _metadata.version("bcvt-jax")
except _metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+local"
