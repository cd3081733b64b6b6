"""feh_jax: a differentiable JAX simulator of cantilever flow energy harvesters.

Reference: G. Sciortino, V. Lombardi, P. Prestininzi, "Modelling of Cantilever-Based Flow
Energy Harvesters Featuring C-Shaped Vibration Inducers: The Role of the Fluid/Beam
Interaction", Appl. Sci. 2023, 13, 416. Equation numbers in the docstrings are the paper's.

Importing `feh_jax` turns on float64 in JAX (`jax_enable_x64`): all simulation and
calibration run in double precision.
"""

import jax

# The limit cycle sits close to static divergence (the beta term cancels most of the
# structural stiffness), which float32 cannot resolve; hence float64 everywhere.
jax.config.update("jax_enable_x64", True)

from ._adequacy import Adequacy as Adequacy
from ._adequacy import adequacy as adequacy
from ._adequacy import chi2_sf as chi2_sf
from ._adequacy import line_pattern as line_pattern
from ._beam import Beam as Beam
from ._beam import ModalConstants as ModalConstants
from ._beam import cantilever_roots as cantilever_roots
from ._beam import modal_constants as modal_constants
from ._beam import mode_shape as mode_shape
from ._beam import tip_mass_root as tip_mass_root
from ._calibrate import CalibrationResult as CalibrationResult
from ._calibrate import calibrate as calibrate
from ._channels import ChannelWarning as ChannelWarning
from ._channels import observe_channel as observe_channel
from ._coefficient import Coefficient as Coefficient
from ._compile import cache_dir as cache_dir
from ._compile import enable_compilation_cache as enable_compilation_cache
from ._continuation import Branch as Branch
from ._continuation import continuation as continuation
from ._data import Campaign as Campaign
from ._data import Record as Record
from ._data import load_campaign as load_campaign
from ._data import load_record as load_record
from ._data import save_campaign as save_campaign
from ._data import validate_record as validate_record
from ._defaults import PAPER as PAPER
from ._defaults import U_DEFAULT as U_DEFAULT
from ._defaults import coefficient_table as coefficient_table
from ._defaults import default_electrical as default_electrical
from ._defaults import default_model as default_model
from ._defaults import default_piezo_model as default_piezo_model
from ._defaults import default_table as default_table
from ._defaults import reconstructed_record as reconstructed_record
from ._defaults import shell_coefficients as shell_coefficients
from ._design import DesignResult as DesignResult
from ._design import DesignSettings as DesignSettings
from ._design import design_start as design_start
from ._design import optimize_design as optimize_design
from ._design import power_map as power_map
from ._design import transient_steady_state as transient_steady_state
from ._diagnose import CANDIDATES as CANDIDATES
from ._diagnose import DiagnoseSettings as DiagnoseSettings
from ._diagnose import Diagnosis as Diagnosis
from ._diagnose import DiscoverSettings as DiscoverSettings
from ._diagnose import diagnose as diagnose
from ._discovery.truth import discovered_force_r2 as discovered_force_r2
from ._effects import EFFECTS as EFFECTS
from ._effects import AbstractEffect as AbstractEffect
from ._effects import AddedMass as AddedMass
from ._effects import AxialTipForce as AxialTipForce
from ._effects import CubicStiffness as CubicStiffness
from ._effects import FluidBeamPosition as FluidBeamPosition
from ._effects import FluidBeamVelocity as FluidBeamVelocity
from ._effects import LiftOffset as LiftOffset
from ._effects import QuadraticDamping as QuadraticDamping
from ._effects import StructuralDamping as StructuralDamping
from ._effects import VortexShedding as VortexShedding
from ._effects import make_effect as make_effect
from ._equivalent_beam import EquivalentBeamProblem as EquivalentBeamProblem
from ._equivalent_beam import equivalent_beam as equivalent_beam
from ._equivalent_beam import infer_beam_width as infer_beam_width
from ._fit import SimSettings as SimSettings
from ._fit_validity import check_fit as check_fit
from ._force_table import ForceTable as ForceTable
from ._forcing import SIGN_WIDTH as SIGN_WIDTH
from ._forcing import quasi_steady_force as quasi_steady_force
from ._forcing import relative_flow as relative_flow
from ._galloping import PARKINSON_SMITH as PARKINSON_SMITH
from ._galloping import parkinson_smith_cfy as parkinson_smith_cfy
from ._galloping import parkinson_smith_table as parkinson_smith_table
from ._harvester_continuation import harvester_continuation as harvester_continuation
from ._hopf import hopf_cycle as hopf_cycle
from ._hopf import hopf_normal_form as hopf_normal_form
from ._infer_defaults import infer_patch as infer_patch
from ._loss import LossSettings as LossSettings
from ._loss import make_target as make_target
from ._loss import spectral_features as spectral_features
from ._loss import spectral_loss as spectral_loss
from ._loss import spectral_residuals as spectral_residuals
from ._memory_maps import guard_memory_maps as guard_memory_maps
from ._model import Fluid as Fluid
from ._model import Harvester as Harvester
from ._model import Modal as Modal
from ._model import ModalState as ModalState
from ._model import VibrationInducer as VibrationInducer
from ._model import divergence_beta as divergence_beta
from ._model import observe as observe
from ._model import vector_field as vector_field
from ._orbit import Orbit as Orbit
from ._orbit import adaptive_multipliers as adaptive_multipliers
from ._orbit import floquet_multipliers as floquet_multipliers
from ._orbit import half_peak_to_peak as half_peak_to_peak
from ._orbit import harvester_orbit as harvester_orbit
from ._orbit import periodic_orbit as periodic_orbit
from ._params import load_params as load_params
from ._params import model_from_dict as model_from_dict
from ._params import model_to_dict as model_to_dict
from ._params import save_params as save_params
from ._piezo import Electrical as Electrical
from ._piezo import patch_coupling as patch_coupling
from ._piezo import plane_stress_constants as plane_stress_constants
from ._piezo import unimorph_section as unimorph_section
from ._power import power_balance as power_balance
from ._signatures import extra_lines as extra_lines
from ._signatures import noise_scatter as noise_scatter
from ._signatures import signature as signature
from ._simulate import Trajectory as Trajectory
from ._simulate import initial_state as initial_state
from ._simulate import sample_times as sample_times
from ._simulate import simulate as simulate
from ._spectra import amplitude_spectrum as amplitude_spectrum
from ._spectra import dominant_harmonic as dominant_harmonic
from ._spectra import noise_variance as noise_variance
from ._spectra import oscillation as oscillation
from ._spectra import steady_part as steady_part
from ._spectra import whole_periods as whole_periods
from ._stability import critical_velocities as critical_velocities
from ._stability import linear_frequency as linear_frequency
from ._stability import rest_bifurcations as rest_bifurcations
from ._stability import rest_eigenvalues as rest_eigenvalues
from ._stability import static_divergence as static_divergence
from ._sweep import STATUS as STATUS
from ._sweep import SweepResult as SweepResult
from ._sweep import sweep as sweep
from ._synthetic import synthetic_campaign as synthetic_campaign
from ._validity import ValidityIssue as ValidityIssue
from ._validity import ValidityWarning as ValidityWarning
from ._validity import check_campaign as check_campaign
from ._validity import check_record as check_record
from ._validity import check_run as check_run
from ._validity import validity as validity

__version__ = "0.3.0"


def __getattr__(name):
    # `fj.plots` without importing matplotlib at `import feh_jax` (start-up time).
    if name == "plots":
        import importlib

        return importlib.import_module(".plots", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
