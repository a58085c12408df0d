"""Parameter records of the tractor–implement model, its controller and the test scenario.

Every record is a frozen attrs class validated once at construction. Each numeric field carries
its allowed range, unit, description and source (``paper`` or ``assumption``, as labelled in
doc/model.md) in its metadata; the same metadata feeds the YAML loader and ``--set`` here, the
ROS parameter descriptors of the nodes (``ros/parameters.py``), the JSON Schemas in config/ and
the tables of doc/parameters.md (``param_docs.py``), so the files, the code, the nodes and the
docs cannot drift apart.

Configuration files use the ROS 2 parameter-file form::

    /**:
      ros__parameters:
        vehicle:
          m_t_kg: 8639.7
          front_tire: {b: 16.0, c: 1.4, d_n: 55275.38}
        ...

Nested mappings become dotted ROS parameter names (``vehicle.front_tire.b``). The core reads
only the ``/**`` section (the configuration shared by every node); sections named after a node
hold that node's runtime options and are ignored here.
"""

from __future__ import annotations

import math
import os
import pathlib
import re
from typing import Any, Callable, Mapping, TypedDict, TypeVar, cast

import attrs
import yaml

from .errors import ConfigError

T = TypeVar('T')

SHARED_SECTION = '/**'


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``1e6`` and ``1.0e6`` are numbers, as ROS 2's
    own parameter parser reads them (PyYAML's YAML 1.1 rules make them strings)."""


_Yaml12Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(
        r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$'
        r'|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$'
    ),
    list('-+0123456789.'),
)


def load_yaml(text: str) -> Any:
    """Parse YAML text as the project's files and ``--set`` values are read (YAML 1.2
    numbers).

    Raises
    ------
    yaml.YAMLError
        If the text is not YAML.
    """
    return yaml.load(text, Loader=_Yaml12Loader)  # noqa: S506 (a safe loader subclass)


def yaml_error_line(path: str | os.PathLike[str], err: yaml.YAMLError) -> str:
    """One line for a file that is not YAML: ``"PATH line L, column C: not valid YAML (what)"``
    (PyYAML's own message spans several lines)."""
    mark = getattr(err, 'problem_mark', None) or getattr(err, 'context_mark', None)
    where = f' line {mark.line + 1}, column {mark.column + 1}' if mark is not None else ''
    what = getattr(err, 'problem', None) or getattr(err, 'context', None) or ''
    what = ' '.join(str(what).split())
    return f'{path}{where}: not valid YAML' + (f' ({what})' if what else '')


# --- declaring a parameter ---------------------------------------------------------------
# Each helper returns an attrs field whose metadata (unit, description, source, range,
# choices) is the one description the validators here, parameter_specs (the ROS parameter
# descriptors), config/schema.json and the tables of doc/parameters.md are made from. A new
# parameter is one line ``name_unit: float = _num(default, unit=..., doc=..., lo=..., hi=...)``
# in its record (doc/parameters.md, "Adding a parameter").


class FieldMeta(TypedDict, total=False):
    """What a field declares about itself (the helpers below write it)."""

    unit: str
    doc: str
    source: str | None
    lo: float | None
    hi: float | None
    lo_open: bool
    integer: bool
    choices: tuple[str, ...]
    record: bool


ParamValue = float | int | str
"""The value of one (leaf) parameter."""


def _range_text(meta: FieldMeta) -> str:
    lo, hi = meta.get('lo'), meta.get('hi')
    left = '(' if meta.get('lo_open') else '['
    lo_s = '-inf' if lo is None else f'{lo:g}'
    hi_s = 'inf' if hi is None else f'{hi:g}'
    return f'{left}{lo_s}, {hi_s}]'


class FieldError(ConfigError):
    """A single field is invalid; ``field`` names it so loaders can prefix its path."""

    def __init__(self, record: str, field_name: str, detail: str) -> None:
        self.field = field_name
        self.detail = detail
        super().__init__(f'{record}.{field_name} {detail}')


def _as_float(value: object) -> object:
    """An integer (YAML ``8000``, ROS ``-p x:=10``) becomes a float; anything else is left for
    the validator to judge."""
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


def _as_int(value: object) -> object:
    """An integral float (YAML ``2.0``, a ROS double) becomes an integer."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _meta(field: attrs.Attribute[Any]) -> FieldMeta:
    return cast(FieldMeta, field.metadata)  # read-only (a mappingproxy)


def _check_number(record: object, field: attrs.Attribute[Any], value: object) -> None:
    meta = _meta(field)
    rng = _range_text(meta)
    if not isinstance(value, float):
        detail = f'= {value!r} is not a number (allowed range {rng} {meta["unit"]})'
        raise FieldError(type(record).__name__, field.name, detail)
    lo, hi = meta['lo'], meta['hi']
    bad = not math.isfinite(value)
    bad = bad or (lo is not None and (value <= lo if meta['lo_open'] else value < lo))
    bad = bad or (hi is not None and value > hi)
    if bad:
        detail = f'= {value!r} is outside the allowed range {rng} {meta["unit"]}'.rstrip()
        raise FieldError(type(record).__name__, field.name, detail)


def _check_integer(record: object, field: attrs.Attribute[Any], value: object) -> None:
    meta = _meta(field)
    if not isinstance(value, int) or isinstance(value, bool):
        detail = f'= {value!r} is not an integer (allowed range {_range_text(meta)})'
        raise FieldError(type(record).__name__, field.name, detail)
    lo, hi = meta.get('lo'), meta.get('hi')
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        detail = f'= {value!r} is outside the allowed range {_range_text(meta)}'
        raise FieldError(type(record).__name__, field.name, detail)


def _check_text(record: object, field: attrs.Attribute[Any], value: object) -> None:
    if not isinstance(value, str):
        raise FieldError(type(record).__name__, field.name, f'= {value!r} must be a string')
    choices = _meta(field).get('choices')
    if choices is not None and value not in choices:
        raise FieldError(
            type(record).__name__, field.name, f'= {value!r} is not one of {", ".join(choices)}'
        )


def _num(
    default: float,
    *,
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    source: str = 'paper',
) -> Any:
    """Declare a finite float field (``lo < x`` when ``lo_open`` else ``lo <= x``; ``x <= hi``);
    an integer is stored as a float, a bool or a string is refused."""
    return attrs.field(
        default=float(default),
        converter=_as_float,
        validator=_check_number,
        metadata={
            'unit': unit,
            'doc': doc,
            'lo': lo,
            'hi': hi,
            'lo_open': lo_open,
            'source': source,
        },
    )


def _int(default: int, *, unit: str, doc: str, lo: int, hi: int, source: str = 'assumption') -> Any:
    """Declare an integer field ``lo <= n <= hi`` (an integral float is accepted)."""
    return attrs.field(
        default=default,
        converter=_as_int,
        validator=_check_integer,
        metadata={
            'unit': unit,
            'doc': doc,
            'lo': lo,
            'hi': hi,
            'lo_open': False,
            'source': source,
            'integer': True,
        },
    )


def _choice(default: str, choices: tuple[str, ...], *, doc: str, source: str = 'assumption') -> Any:
    """Declare a string field restricted to ``choices``."""
    return attrs.field(
        default=default,
        validator=_check_text,
        metadata={'choices': choices, 'doc': doc, 'source': source, 'unit': ''},
    )


def _text(default: str, *, doc: str) -> Any:
    """Declare a free string field (a file name, a label)."""
    return attrs.field(
        default=default,
        validator=_check_text,
        metadata={'doc': doc, 'unit': '', 'source': 'assumption'},
    )


def _record(factory: Callable[[], object], *, doc: str, source: str | None = None) -> Any:
    """Nested record; ``source`` overrides the label of all its fields (paper/assumption)."""
    return attrs.field(factory=factory, metadata={'doc': doc, 'source': source, 'record': True})


def _fields(cls: type) -> dict[str, attrs.Attribute[Any]]:
    """The declared fields of record ``cls``, in order."""
    return attrs.fields_dict(cls)


def field_metadata(cls: type, name: str) -> FieldMeta:
    """Unit, description, source, range or choices of field ``name`` of record ``cls``.

    Raises
    ------
    KeyError
        If ``cls`` has no field ``name``.
    """
    return cast(FieldMeta, dict(_fields(cls)[name].metadata))


def _default_record(field: attrs.Attribute[Any]) -> Any:
    """The default value of a nested-record field (its factory's record)."""
    factory: Any = field.default
    return factory.factory()


class _Validated:
    """Mixin of every record (``@attrs.frozen class X(_Validated)``): attrs checks each field
    at construction (converter, then validator); cross-field checks run after them."""

    def __attrs_post_init__(self) -> None:
        self._check()

    def _check(self) -> None:
        """Cross-field checks; override where needed."""


@attrs.frozen
class TireParams(_Validated):
    """Simplified Pacejka tire ``F(α) = D sin(C arctan(B α))`` (doc/model.md §3)."""

    b: float = _num(16.0, unit='1/rad', doc='stiffness factor B', lo=0.0, lo_open=True)
    c: float = _num(
        1.4,
        unit='',
        doc='shape factor C (1 < C < 2: the force has a peak)',
        lo=1.0,
        hi=1.999,
        lo_open=True,
    )
    d_n: float = _num(55275.38, unit='N', doc='peak lateral force D', lo=0.0, lo_open=True)

    @property
    def alpha_max_rad(self) -> float:
        """Slip angle of the force peak, end of the monotone (invertible) branch."""
        return math.tan(math.pi / (2.0 * self.c)) / self.b

    def scaled(self, d_factor: float) -> 'TireParams':
        return TireParams(b=self.b, c=self.c, d_n=self.d_n * d_factor)


def _front_tire() -> TireParams:
    return TireParams(16.0, 1.4, 55275.38)


def _rear_tire() -> TireParams:
    return TireParams(16.0, 1.5, 36850.28)


def _implement_tire() -> TireParams:
    return TireParams(16.0, 1.5, 18680.0)


@attrs.frozen
class VehicleParams(_Validated):
    """Tractor and towed implement, single-track model (doc/model.md §2)."""

    m_t_kg: float = _num(8639.7, unit='kg', doc='tractor mass', lo=0.0, lo_open=True)
    m_i_kg: float = _num(1956.8, unit='kg', doc='implement mass', lo=0.0, lo_open=True)
    j_t_kgm2: float = _num(
        3392.4, unit='kg m^2', doc='tractor yaw inertia about its CG', lo=0.0, lo_open=True
    )
    j_i_kgm2: float = _num(
        6018.9, unit='kg m^2', doc='implement yaw inertia about its CG', lo=0.0, lo_open=True
    )
    l_f_t_m: float = _num(1.7, unit='m', doc='tractor CG to front axle', lo=0.0, lo_open=True)
    l_r_t_m: float = _num(1.2, unit='m', doc='tractor CG to rear axle', lo=0.0, lo_open=True)
    l_p_m: float = _num(2.1, unit='m', doc='tractor CG to hitch point', lo=0.0, lo_open=True)
    l_f_i_m: float = _num(3.62, unit='m', doc='hitch point to implement CG', lo=0.0, lo_open=True)
    l_r_i_m: float = _num(0.1, unit='m', doc='implement CG to implement axle', lo=0.0)
    front_tire: TireParams = _record(_front_tire, doc='tractor front axle tire (paper)')
    rear_tire: TireParams = _record(_rear_tire, doc='tractor rear axle tire (paper)')
    implement_tire: TireParams = _record(
        _implement_tire, doc='implement axle tire (mu=1 x static axle load)', source='assumption'
    )

    def scaled(self, factors: 'PlantFactors') -> 'VehicleParams':
        """Return the true plant obtained by multiplying the nominal values by ``factors``."""
        return attrs.evolve(
            self,
            m_t_kg=self.m_t_kg * factors.m_t,
            m_i_kg=self.m_i_kg * factors.m_i,
            j_t_kgm2=self.j_t_kgm2 * factors.j_t,
            j_i_kgm2=self.j_i_kgm2 * factors.j_i,
            front_tire=self.front_tire.scaled(factors.d_f_t),
            rear_tire=self.rear_tire.scaled(factors.d_r_t),
            implement_tire=self.implement_tire.scaled(factors.d_r_i),
        )


@attrs.frozen
class PlantFactors(_Validated):
    """Multiplicative factors from the nominal model to the true plant (doc/model.md §8)."""

    m_t: float = _num(1.0, unit='', doc='tractor mass factor', lo=0.0, hi=10.0, lo_open=True)
    m_i: float = _num(1.0, unit='', doc='implement mass factor', lo=0.0, hi=10.0, lo_open=True)
    j_t: float = _num(1.0, unit='', doc='tractor inertia factor', lo=0.0, hi=10.0, lo_open=True)
    j_i: float = _num(1.0, unit='', doc='implement inertia factor', lo=0.0, hi=10.0, lo_open=True)
    d_f_t: float = _num(
        1.0, unit='', doc='front tire peak-force factor', lo=0.0, hi=10.0, lo_open=True
    )
    d_r_t: float = _num(
        1.0, unit='', doc='rear tire peak-force factor', lo=0.0, hi=10.0, lo_open=True
    )
    d_r_i: float = _num(
        1.0, unit='', doc='implement tire peak-force factor', lo=0.0, hi=10.0, lo_open=True
    )


NOMINAL_FACTORS = PlantFactors()
PERTURBED_FACTORS = PlantFactors(
    m_t=1.08, m_i=1.10, j_t=0.92, j_i=1.07, d_f_t=0.92, d_r_t=0.90, d_r_i=0.90
)


@attrs.frozen
class PlantParams(_Validated):
    """The simulated (true) plant: which parameters and which actuator form."""

    model: str = _choice(
        'perturbed',
        ('nominal', 'perturbed', 'factors'),
        doc='true parameters: nominal, the perturbed set of doc/model.md §8, or the factors below',
    )
    form: str = _choice(
        'angle',
        ('angle', 'force'),
        doc='AFS enters as a steer angle (angle, steer-by-wire) or as the '
        "paper's lateral-force increment (force)",
    )
    steer_hold: str = _choice(
        'first_order',
        ('first_order', 'zero_order'),
        doc="how the driver's angle moves between control ticks: "
        'first_order (continuous steering wheel, default) or '
        'zero_order (held, as a Simulink zero-order hold)',
    )
    max_step_s: float = _num(
        0.001,
        unit='s',
        doc='largest internal RK4 step (doc/model.md §4: <= 1 ms)',
        lo=0.0,
        hi=0.001,
        lo_open=True,
        source='assumption',
    )
    factors: PlantFactors = _record(PlantFactors, doc="factors used when model is 'factors'")

    @property
    def true_factors(self) -> PlantFactors:
        return {
            'nominal': NOMINAL_FACTORS,
            'perturbed': PERTURBED_FACTORS,
            'factors': self.factors,
        }[self.model]


def _ref_front() -> TireParams:
    return TireParams(16.0, 1.4, 60000.0)


def _ref_rear() -> TireParams:
    return TireParams(16.0, 1.5, 40000.0)


@attrs.frozen
class ReferenceParams(_Validated):
    """Ideal tractor (doc/model.md §5): nominal tractor, no implement, reference tires."""

    front_tire: TireParams = _record(_ref_front, doc='reference front tire (paper)')
    rear_tire: TireParams = _record(_ref_rear, doc='reference rear tire (paper)')
    speed_filter_s: float = _num(
        0.5,
        unit='s',
        doc='time constant of the first-order filter on the measured speed '
        'the reference and the predictive law run at (0: the measurement '
        'itself; a constant exact speed passes unchanged)',
        lo=0.0,
        hi=30.0,
        source='assumption',
    )


@attrs.frozen
class ManeuverParams(_Validated):
    """Driver steering input, defined at the steering wheel and rate limited (doc/model.md §8)."""

    kind: str = _choice(
        'double_step',
        ('double_step', 'step', 'ramp', 'sine', 'chirp', 'csv'),
        doc='maneuver shape',
        source='paper',
    )
    amplitude_deg: float = _num(
        50.0, unit='deg', doc='steering-wheel amplitude', lo=-720.0, hi=720.0
    )
    steering_ratio: float = _num(
        16.0,
        unit='',
        doc='steering-wheel to road-wheel ratio',
        lo=1.0,
        hi=100.0,
        source='assumption',
    )
    rate_limit_deg_s: float = _num(
        400.0,
        unit='deg/s',
        doc='steering-wheel rate limit',
        lo=0.0,
        hi=1.0e4,
        lo_open=True,
        source='assumption',
    )
    t_start_s: float = _num(1.0, unit='s', doc='start of the maneuver', lo=0.0)
    t_reverse_s: float = _num(12.5, unit='s', doc='double step: time of the opposite step', lo=0.0)
    t_end_s: float = _num(25.0, unit='s', doc='double step/sine/chirp: back to zero', lo=0.0)
    ramp_rate_deg_s: float = _num(
        10.0,
        unit='deg/s',
        doc='ramp: steering-wheel rate',
        lo=-1.0e4,
        hi=1.0e4,
        source='assumption',
    )
    frequency_hz: float = _num(
        0.2,
        unit='Hz',
        doc='sine frequency / chirp start frequency',
        lo=0.0,
        hi=50.0,
        lo_open=True,
        source='assumption',
    )
    frequency_end_hz: float = _num(
        1.0,
        unit='Hz',
        doc='chirp end frequency',
        lo=0.0,
        hi=50.0,
        lo_open=True,
        source='assumption',
    )
    csv_path: str = _text(
        '',
        doc='csv: file with columns t_s and steer_wheel_deg or '
        'steer_wheel_rad (relative paths: to the config file)',
    )

    def _check(self) -> None:
        if self.kind == 'double_step' and not (self.t_start_s <= self.t_reverse_s <= self.t_end_s):
            raise ConfigError(
                f'ManeuverParams: double step needs t_start_s <= t_reverse_s <= t_end_s, got '
                f'{self.t_start_s:g}, {self.t_reverse_s:g}, {self.t_end_s:g} s'
            )
        if self.kind == 'csv' and not self.csv_path:
            raise ConfigError("ManeuverParams.csv_path must name a file when kind is 'csv'")


@attrs.frozen
class LimitParams(_Validated):
    """Actuator limits applied after the control law (assumptions: the paper gives none)."""

    afs_angle_max_deg: float = _num(
        10.0,
        unit='deg',
        doc='AFS corrective angle magnitude',
        lo=0.0,
        hi=45.0,
        lo_open=True,
        source='assumption',
    )
    afs_rate_max_deg_s: float = _num(
        60.0,
        unit='deg/s',
        doc='AFS corrective angle rate',
        lo=0.0,
        hi=1.0e4,
        lo_open=True,
        source='assumption',
    )
    yaw_moment_max_nm: float = _num(
        30000.0,
        unit='N m',
        doc='RTV yaw moment magnitude',
        lo=0.0,
        hi=1.0e6,
        lo_open=True,
        source='assumption',
    )
    yaw_moment_rate_max_nm_s: float = _num(
        3.0e5,
        unit='N m/s',
        doc='RTV yaw moment rate',
        lo=0.0,
        hi=1.0e9,
        lo_open=True,
        source='assumption',
    )


@attrs.frozen
class ControllerParams(_Validated):
    """Tracking control law (doc/model.md §6, §7)."""

    mode: str = _choice(
        'hosm',
        ('none', 'pi', 'hosm', 'sampled', 'predictive'),
        doc='none: open loop; pi: paper law without estimator; hosm: paper '
        'law with super-twisting estimator; sampled: sampled-data law; '
        'predictive: model matching with observer and predictor '
        '(doc/model.md §11)',
    )
    period_s: float = _num(
        0.001, unit='s', doc='control period h', lo=0.0, hi=0.1, lo_open=True, source='assumption'
    )
    k_p_y: float = _num(
        10.0, unit='1/s', doc='proportional gain, lateral velocity', lo=0.0, lo_open=True
    )
    k_p_z: float = _num(10.0, unit='1/s', doc='proportional gain, yaw rate', lo=0.0, lo_open=True)
    k_i_y: float = _num(
        8.0, unit='1/s^2', doc='integral gain, lateral velocity', lo=0.0, lo_open=True
    )
    k_i_z: float = _num(5.0, unit='1/s^2', doc='integral gain, yaw rate', lo=0.0, lo_open=True)
    newton_steps: int = _int(2, unit='', doc='sampled law: Newton iterations per tick', lo=1, hi=10)
    limits: LimitParams = _record(LimitParams, doc='actuator limits')


@attrs.frozen
class EstimatorParams(_Validated):
    """Super-twisting estimator per channel (doc/model.md §6, §7)."""

    discretisation: str = _choice(
        'implicit',
        ('implicit', 'explicit'),
        doc='implicit (Acary-Brogliato) or explicit Euler update',
    )
    lambda1_y: float = _num(
        2.0,
        unit='(m/s)^0.5/s^0.5',
        doc='lambda_1, lateral channel',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    lambda2_y: float = _num(
        2.0,
        unit='m/s^3',
        doc='lambda_2, lateral channel',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    lambda1_z: float = _num(
        2.0,
        unit='(rad/s)^0.5/s^0.5',
        doc='lambda_1, yaw channel',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    lambda2_z: float = _num(
        2.0, unit='rad/s^3', doc='lambda_2, yaw channel', lo=0.0, lo_open=True, source='assumption'
    )


@attrs.frozen
class ObserverParams(_Validated):
    """Lateral-velocity observer of the predictive law (``core/observer.py``, doc/model.md
    §11). Measurement variances come from ``sensors``; these are its process noise (random-walk
    intensities, variance per second) and its outlier and health tests."""

    q_state: float = _num(
        1.0e-4,
        unit='SI^2/s',
        doc='process noise of v_y, yaw rates and hitch angle beyond the lumped uncertainty',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    q_d_y: float = _num(
        1.0,
        unit='(m/s^2)^2/s',
        doc='random walk of the lateral uncertainty d_y',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    q_d_z: float = _num(
        1.0,
        unit='(rad/s^2)^2/s',
        doc='random walk of the yaw uncertainty d_z',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    q_d_i: float = _num(
        1.0,
        unit='(rad/s^2)^2/s',
        doc='random walk of the implement yaw uncertainty d_i',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    q_a_y_offset: float = _num(
        1.0e-3,
        unit='(m/s^2)^2/s',
        doc='random walk of the accelerometer offset (bias, slope)',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    outlier_sigma: float = _num(
        6.0,
        unit='',
        doc='a sample whose innovation exceeds this many standard deviations is rejected',
        lo=1.0,
        source='assumption',
    )
    health_window_s: float = _num(
        2.0,
        unit='s',
        doc='averaging time of the normalised innovation squared (NIS)',
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    health_limit: float = _num(
        4.0,
        unit='',
        doc='mean NIS above this: the sensors are worse '
        'than their noise model, the estimate is not '
        'published',
        lo=1.0,
        lo_open=True,
        source='assumption',
    )


@attrs.frozen
class PredictiveParams(_Validated):
    """The predictive model-matching law (``core/predictive.py``, doc/model.md §11)."""

    engage_error_y_mps: float = _num(
        2.0e-3,
        unit='m/s',
        doc="the correction starts when the uncorrected model's or the "
        "observer's estimated |e_y| exceeds this (full at twice)",
        lo=0.0,
        lo_open=True,
        source='assumption',
    )
    engage_error_z_rps: float = _num(
        1.0e-3, unit='rad/s', doc='likewise for |e_z|', lo=0.0, lo_open=True, source='assumption'
    )
    release_s: float = _num(
        2.0,
        unit='s',
        doc='time constant of the engagement level going down (it rises at once)',
        lo=0.0,
        source='assumption',
    )
    significance: float = _num(
        3.0,
        unit='',
        doc="the observer's disturbance estimate is used "
        'beyond this many of its standard deviations',
        lo=0.0,
        source='assumption',
    )
    disturbance_filter_s: float = _num(
        0.5,
        unit='s',
        doc="time constant of the low-pass filter on the observer's disturbance "
        'estimate before it is used: only what changes slower than the '
        'loop can act is cancelled (0: no filter)',
        lo=0.0,
        hi=60.0,
        source='assumption',
    )
    command_lag_s: float = _num(
        0.05,
        unit='s',
        doc='the law low-passes its command to an actuator whose lag is shorter '
        'than this, by the difference (0: never)',
        lo=0.0,
        hi=1.0,
        source='assumption',
    )
    relaxation_s: float = _num(
        0.05,
        unit='s',
        doc="both commands move toward the law's request with at least this "
        "time constant, whatever the actuators' lag: the request depends, "
        'through the prediction, on the commands last sent, and near the '
        "front tire's peak or its slip limit by more than one for one, "
        'so unrelaxed it alternates every period (0: never relaxed)',
        lo=0.0,
        hi=1.0,
        source='assumption',
    )
    front_grip_reserve: float = _num(
        0.1,
        unit='',
        doc="share of the front tire's peak force the law plans to leave unused: "
        'the allocation keeps the front slip predicted for when the command '
        'acts below the slip of the rest (0: up to the peak; at least '
        'front_grip_backstop)',
        lo=0.0,
        hi=0.9,
        source='assumption',
    )
    front_grip_backstop: float = _num(
        0.07,
        unit='',
        doc="share of the front tire's peak force the law's AFS angle never "
        "uses: the angle it asks for keeps the front slip at the observer's "
        'estimate of the tractor now below the slip of the rest (at most '
        'front_grip_reserve; 0: up to the peak)',
        lo=0.0,
        hi=0.9,
        source='assumption',
    )
    slip_offset_filter_s: float = _num(
        4.0,
        unit='s',
        doc='time constant of the low-pass filter on the difference between '
        "the front slip at the observer's estimate and at the internal "
        'model, which corrects the predicted slip the law plans with',
        lo=0.0,
        lo_open=True,
        hi=60.0,
        source='assumption',
    )
    k_y: float = _num(
        0.0,
        unit='1/s',
        doc="damping of the model's lateral-velocity error",
        lo=0.0,
        source='assumption',
    )
    k_z: float = _num(
        0.0, unit='1/s', doc="damping of the model's yaw-rate error", lo=0.0, source='assumption'
    )
    k_i_y: float = _num(
        4.0,
        unit='1/s^2',
        doc="integral trim of the observer's lateral-velocity "
        'error, active only while a disturbance is '
        'cancelled',
        lo=0.0,
        source='assumption',
    )
    k_i_z: float = _num(
        4.0,
        unit='1/s^2',
        doc="integral trim of the observer's yaw-rate error, likewise",
        lo=0.0,
        source='assumption',
    )

    def _check(self) -> None:
        if self.front_grip_backstop > self.front_grip_reserve:
            raise ConfigError(
                f'PredictiveParams: front_grip_backstop '
                f'({self.front_grip_backstop:g}) must not exceed '
                f'front_grip_reserve ({self.front_grip_reserve:g}): the angle '
                'would be cut before the plan reached its own limit'
            )


@attrs.frozen
class ScenarioParams(_Validated):
    """Operating point, speed profile and duration of a run (doc/model.md §8, §10).

    The longitudinal speed is prescribed: ``constant`` (``v_x_kmh``), a ``ramp`` from
    ``v_x_kmh`` to ``v_x_end_kmh`` between ``ramp_start_s`` and ``ramp_end_s``, or a ``csv``
    profile (columns ``t_s`` and ``v_x_kmh`` or ``v_x_mps``, linear between rows, held beyond).
    The plant is quasi-static in ``v_x`` (its ``v̇_x`` terms are neglected, doc/model.md §9).
    """

    name: str = _text('paper', doc='scenario name (reports and file names)')
    v_x_kmh: float = _num(
        7.0,
        unit='km/h',
        doc='longitudinal speed (constant, or at the start of a ramp)',
        lo=0.5,
        hi=100.0,
    )
    duration_s: float = _num(
        35.0, unit='s', doc='simulated duration', lo=0.0, hi=3600.0, lo_open=True
    )
    speed_profile: str = _choice(
        'constant',
        ('constant', 'ramp', 'csv'),
        doc='longitudinal speed: constant, ramp or csv profile',
    )
    v_x_end_kmh: float = _num(
        7.0, unit='km/h', doc='ramp: speed after the ramp', lo=0.5, hi=100.0, source='assumption'
    )
    ramp_start_s: float = _num(0.0, unit='s', doc='ramp: start time', lo=0.0, source='assumption')
    ramp_end_s: float = _num(0.0, unit='s', doc='ramp: end time', lo=0.0, source='assumption')
    speed_csv_path: str = _text(
        '',
        doc='csv: file with columns t_s and v_x_kmh or v_x_mps '
        '(relative paths: to the config file)',
    )

    @property
    def v_x_mps(self) -> float:
        """Speed at the start of the run (m/s)."""
        return self.v_x_kmh / 3.6

    def _check(self) -> None:
        if self.speed_profile == 'ramp' and not self.ramp_start_s <= self.ramp_end_s:
            raise ConfigError(
                f'ScenarioParams: ramp needs ramp_start_s <= ramp_end_s, got '
                f'{self.ramp_start_s:g} > {self.ramp_end_s:g} s'
            )
        if self.speed_profile == 'csv' and not self.speed_csv_path:
            raise ConfigError(
                "ScenarioParams.speed_csv_path must name a file when speed_profile is 'csv'"
            )


@attrs.frozen
class TerrainParams(_Validated):
    """Side slope and tire-road friction (doc/model.md §9).

    Outside the patch the field has ``slope_deg`` and ``friction_factor``; inside the patch
    ``[patch_start, patch_end)`` (seconds or metres travelled, ``patch_along``) it has
    ``patch_slope_deg`` and ``patch_friction_factor``. The friction factor scales the peak
    force ``D`` of every tire of the true plant; the nominal tires are the factor 1 (a dry
    field).
    """

    slope_deg: float = _num(
        0.0, unit='deg', doc='side slope angle (0: flat)', lo=0.0, hi=30.0, source='assumption'
    )
    downhill_heading_deg: float = _num(
        -90.0,
        unit='deg',
        doc='field-frame direction of steepest descent (-90: to the right '
        'of the initial heading, the tractor driving along the contour)',
        lo=-360.0,
        hi=360.0,
        source='assumption',
    )
    friction_factor: float = _num(
        1.0,
        unit='',
        doc='tire peak-force factor outside the patch',
        lo=0.02,
        hi=2.0,
        source='assumption',
    )
    patch_along: str = _choice(
        'distance', ('distance', 'time'), doc='the patch bounds are metres travelled or seconds'
    )
    patch_start: float = _num(
        0.0, unit='m or s', doc='start of the patch', lo=0.0, source='assumption'
    )
    patch_end: float = _num(
        0.0,
        unit='m or s',
        doc='end of the patch (equal to the start: no patch)',
        lo=0.0,
        source='assumption',
    )
    patch_slope_deg: float = _num(
        0.0, unit='deg', doc='side slope inside the patch', lo=0.0, hi=30.0, source='assumption'
    )
    patch_friction_factor: float = _num(
        1.0,
        unit='',
        doc='tire peak-force factor inside the patch',
        lo=0.02,
        hi=2.0,
        source='assumption',
    )

    def _check(self) -> None:
        if self.patch_end < self.patch_start:
            raise ConfigError(
                f'TerrainParams: patch_end ({self.patch_end:g}) is before '
                f'patch_start ({self.patch_start:g})'
            )


@attrs.frozen
class SensorChannelParams(_Validated):
    """One measured quantity: ``y_meas(t_k) = Q(y(t_k − L) + b + β + n)`` (doc/model.md §9).

    Values are in the channel's SI unit (:data:`SENSOR_CHANNELS`). The sensor updates at
    ``rate_hz`` (0: at every control tick) and the last value is held between updates; an
    update is dropped with probability ``dropout`` (the held value then ages).
    """

    rate_hz: float = _num(
        0.0,
        unit='Hz',
        doc='update rate (0: every control tick)',
        lo=0.0,
        hi=1.0e4,
        source='assumption',
    )
    latency_s: float = _num(
        0.0,
        unit='s',
        doc='latency L: the value is the truth of t - L',
        lo=0.0,
        hi=2.0,
        source='assumption',
    )
    noise_std: float = _num(
        0.0,
        unit='SI',
        doc='white noise, standard deviation per update',
        lo=0.0,
        source='assumption',
    )
    bias: float = _num(0.0, unit='SI', doc='constant bias b', source='assumption')
    bias_rw: float = _num(
        0.0,
        unit='SI/sqrt(s)',
        doc='bias random walk: the bias drifts by bias_rw * sqrt(dt) per update (std)',
        lo=0.0,
        source='assumption',
    )
    quantum: float = _num(
        0.0, unit='SI', doc='quantisation step (0: none)', lo=0.0, source='assumption'
    )
    dropout: float = _num(
        0.0, unit='', doc='probability that an update is lost', lo=0.0, hi=0.99, source='assumption'
    )


SENSOR_CHANNELS: dict[str, tuple[str, str]] = {
    'tractor_v_x': ('m/s', 'tractor longitudinal velocity v_x'),
    'tractor_v_y': ('m/s', 'tractor lateral velocity v_y at its CG'),
    'tractor_yaw_rate': ('rad/s', 'tractor yaw rate (gyro)'),
    'tractor_a_y': ('m/s^2', 'tractor lateral specific force at its CG (accelerometer)'),
    'implement_v_y': ('m/s', 'implement lateral velocity at its CG'),
    'implement_yaw_rate': ('rad/s', 'implement yaw rate (gyro)'),
    'hitch_angle': ('rad', 'hitch angle theta'),
    'road_wheel_angle': ('rad', "driver's road-wheel angle (steering-wheel sensor / ratio)"),
}
"""Measured channels: unit and meaning, in the order of their random streams."""


def _sensor_channel() -> SensorChannelParams:
    return SensorChannelParams()


def _sensor_field(name: str) -> Any:
    unit, what = SENSOR_CHANNELS[name]
    return _record(_sensor_channel, doc=f'{what} [{unit}]', source='assumption')


@attrs.frozen
class SensorParams(_Validated):
    """What the tractor measures: one :class:`SensorChannelParams` per channel and the seed of
    their noise (doc/model.md §9). The defaults are exact, instantaneous measurements."""

    seed: int = _int(
        0, unit='', doc='seed of the measurement noise (one stream per channel)', lo=0, hi=2**31 - 1
    )
    tractor_v_x: SensorChannelParams = _sensor_field('tractor_v_x')
    tractor_v_y: SensorChannelParams = _sensor_field('tractor_v_y')
    tractor_yaw_rate: SensorChannelParams = _sensor_field('tractor_yaw_rate')
    tractor_a_y: SensorChannelParams = _sensor_field('tractor_a_y')
    implement_v_y: SensorChannelParams = _sensor_field('implement_v_y')
    implement_yaw_rate: SensorChannelParams = _sensor_field('implement_yaw_rate')
    hitch_angle: SensorChannelParams = _sensor_field('hitch_angle')
    road_wheel_angle: SensorChannelParams = _sensor_field('road_wheel_angle')


@attrs.frozen
class AfsActuatorParams(_Validated):
    """AFS actuator: dead time, first-order lag, dead band (doc/model.md §9)."""

    lag_s: float = _num(
        0.0,
        unit='s',
        doc='first-order time constant (0: none)',
        lo=0.0,
        hi=5.0,
        source='assumption',
    )
    dead_time_s: float = _num(
        0.0,
        unit='s',
        doc='dead time (rounded to whole plant substeps)',
        lo=0.0,
        hi=2.0,
        source='assumption',
    )
    dead_band_deg: float = _num(
        0.0,
        unit='deg',
        doc='dead band: commands below it do not move the wheels',
        lo=0.0,
        hi=5.0,
        source='assumption',
    )


@attrs.frozen
class RtvActuatorParams(_Validated):
    """RTV actuator: dead time, first-order lag, dead band (doc/model.md §9)."""

    lag_s: float = _num(
        0.0,
        unit='s',
        doc='first-order time constant (0: none)',
        lo=0.0,
        hi=5.0,
        source='assumption',
    )
    dead_time_s: float = _num(
        0.0,
        unit='s',
        doc='dead time (rounded to whole plant substeps)',
        lo=0.0,
        hi=2.0,
        source='assumption',
    )
    dead_band_nm: float = _num(
        0.0,
        unit='N m',
        doc='dead band: moments below it are not produced',
        lo=0.0,
        hi=1.0e5,
        source='assumption',
    )


@attrs.frozen
class ActuatorParams(_Validated):
    """The by-wire actuators between the commands and the plant (doc/model.md §9). The
    defaults act at once and exactly (the paper's world)."""

    afs: AfsActuatorParams = _record(AfsActuatorParams, doc='active front steering')
    rtv: RtvActuatorParams = _record(RtvActuatorParams, doc='rear torque vectoring')


def _gate_limits() -> LimitParams:
    return LimitParams()


@attrs.frozen
class SafetyParams(_Validated):
    """Safety gate between the control law and the by-wire actuators (``core/safety.py``).

    Every value is an assumption (the paper has no by-wire layer). The plausible ranges are
    generous physical bounds for a tractor in the field: a sample outside them is a sensor or
    bus fault, not a driving situation. Timeouts are per input channel; 0.2 s is ten periods
    of a 50 Hz bus.
    """

    initial_request: str = _choice(
        'engaged',
        ('engaged', 'disengaged'),
        doc='engagement requested at start (the gate still engages only after every required '
        'input has been fresh and valid for hold_s); the SetBool service changes it',
    )
    tractor_twist_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='tractor twist older than this is stale (fault)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    implement_twist_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='implement twist older than this is stale (fault)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    hitch_angle_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='hitch angle older than this is stale (fault)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    road_wheel_angle_timeout_s: float = _num(
        0.2,
        unit='s',
        doc="driver's road-wheel angle older than this is stale (fault)",
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    reference_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='reference model output older than this is stale (fault)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    estimate_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='estimator output older than this is stale (fault; only where the '
        'law uses the estimate)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    tractor_accel_timeout_s: float = _num(
        0.2,
        unit='s',
        doc='tractor lateral specific force older than this is stale (fault; '
        'only where the law needs it: predictive)',
        lo=0.0,
        hi=10.0,
        lo_open=True,
        source='assumption',
    )
    latch_faults: int = _int(
        3,
        unit='',
        doc='this many counted faults (implausible or inconsistent data, a stage '
        'restart) within latch_window_s latch the gate disengaged until the '
        'engage service re-engages it',
        lo=1,
        hi=1000,
    )
    latch_window_s: float = _num(
        30.0,
        unit='s',
        doc='window of the counted faults that latch the gate',
        lo=0.0,
        hi=3600.0,
        lo_open=True,
        source='assumption',
    )
    health_clear_ratio: float = _num(
        0.75,
        unit='',
        doc='a degraded observer is consistent again once its health average is '
        'back below this fraction of observer.health_limit (hysteresis)',
        lo=0.0,
        hi=1.0,
        lo_open=True,
        source='assumption',
    )
    hold_s: float = _num(
        0.5,
        unit='s',
        doc='every engagement condition must hold this long before the law '
        'output is used again (the estimator re-converges meanwhile)',
        lo=0.0,
        hi=60.0,
        source='assumption',
    )
    min_speed_mps: float = _num(
        1.0,
        unit='m/s',
        doc='disengage when the tractor v_x falls below this (the law assumes '
        'forward travel, doc/model.md §2)',
        lo=0.0,
        hi=25.0,
        lo_open=True,
        source='assumption',
    )
    speed_hysteresis_mps: float = _num(
        0.2,
        unit='m/s',
        doc='re-engage only at v_x >= min_speed_mps + this (and at v_x <= max_speed_mps - this)',
        lo=0.0,
        hi=10.0,
        source='assumption',
    )
    max_speed_mps: float = _num(
        25.0,
        unit='m/s',
        doc='disengage when the tractor v_x rises above this: the top of '
        'the speed range the law is validated for',
        lo=0.0,
        hi=100.0,
        lo_open=True,
        source='assumption',
    )
    v_x_min_mps: float = _num(
        -15.0,
        unit='m/s',
        doc='plausible range of measured v_x (tractor and implement): lower end (reversing)',
        lo=-100.0,
        hi=0.0,
        source='assumption',
    )
    v_x_max_mps: float = _num(
        25.0,
        unit='m/s',
        doc='plausible range of measured v_x: upper end (90 km/h)',
        lo=0.0,
        hi=100.0,
        lo_open=True,
        source='assumption',
    )
    v_y_max_mps: float = _num(
        10.0,
        unit='m/s',
        doc='plausible |v_y| (tractor and implement)',
        lo=0.0,
        hi=100.0,
        lo_open=True,
        source='assumption',
    )
    yaw_rate_max_rps: float = _num(
        3.0,
        unit='rad/s',
        doc='plausible |yaw rate| (tractor and implement)',
        lo=0.0,
        hi=50.0,
        lo_open=True,
        source='assumption',
    )
    hitch_angle_max_deg: float = _num(
        80.0,
        unit='deg',
        doc='plausible |hitch angle|',
        lo=0.0,
        hi=180.0,
        lo_open=True,
        source='assumption',
    )
    road_wheel_angle_max_deg: float = _num(
        45.0,
        unit='deg',
        doc="plausible |driver's road-wheel angle|",
        lo=0.0,
        hi=90.0,
        lo_open=True,
        source='assumption',
    )
    a_y_max_mps2: float = _num(
        30.0,
        unit='m/s^2',
        doc='plausible |lateral specific force| (accelerometer, predictive observer)',
        lo=0.0,
        hi=1.0e4,
        lo_open=True,
        source='assumption',
    )
    estimate_y_max_mps2: float = _num(
        20.0,
        unit='m/s^2',
        doc='plausible |chi_2,y| (lumped lateral uncertainty)',
        lo=0.0,
        hi=1.0e4,
        lo_open=True,
        source='assumption',
    )
    estimate_z_max_rps2: float = _num(
        20.0,
        unit='rad/s^2',
        doc="plausible |chi_2,z| (lumped yaw uncertainty) and the implement's |chi_2,i|",
        lo=0.0,
        hi=1.0e4,
        lo_open=True,
        source='assumption',
    )
    limits: LimitParams = _record(
        _gate_limits,
        doc="the gate's own output limits, independent of controller.limits",
        source='assumption',
    )

    def _check(self) -> None:
        if self.min_speed_mps + self.speed_hysteresis_mps >= self.v_x_max_mps:
            raise ConfigError(
                'SafetyParams: min_speed_mps + speed_hysteresis_mps must be below v_x_max_mps '
                f'(else the gate can never engage), got {self.min_speed_mps:g} + '
                f'{self.speed_hysteresis_mps:g} >= {self.v_x_max_mps:g} m/s'
            )
        if (
            self.min_speed_mps + self.speed_hysteresis_mps
            >= self.max_speed_mps - self.speed_hysteresis_mps
        ):
            raise ConfigError(
                'SafetyParams: the validated speed range is empty: min_speed_mps + '
                f'speed_hysteresis_mps ({self.min_speed_mps + self.speed_hysteresis_mps:g} '
                'm/s) must be below max_speed_mps - speed_hysteresis_mps '
                f'({self.max_speed_mps - self.speed_hysteresis_mps:g} m/s)'
            )


@attrs.frozen
class Config(_Validated):
    """Everything a closed-loop run needs."""

    vehicle: VehicleParams = _record(VehicleParams, doc='nominal tractor and implement')
    plant: PlantParams = _record(PlantParams, doc='true (simulated) plant')
    reference: ReferenceParams = _record(ReferenceParams, doc='ideal tractor reference model')
    maneuver: ManeuverParams = _record(ManeuverParams, doc='driver steering')
    controller: ControllerParams = _record(ControllerParams, doc='control law')
    estimator: EstimatorParams = _record(EstimatorParams, doc='super-twisting estimator')
    observer: ObserverParams = _record(
        ObserverParams, doc='lateral-velocity observer (predictive law)'
    )
    predictive: PredictiveParams = _record(PredictiveParams, doc='predictive law')
    scenario: ScenarioParams = _record(ScenarioParams, doc='operating point, speed, duration')
    terrain: TerrainParams = _record(TerrainParams, doc='side slope and friction')
    sensors: SensorParams = _record(SensorParams, doc='what the tractor measures')
    actuators: ActuatorParams = _record(ActuatorParams, doc='by-wire actuator dynamics')
    safety: SafetyParams = _record(SafetyParams, doc='safety gate of by-wire operation')

    @property
    def true_vehicle(self) -> VehicleParams:
        """Parameters of the simulated plant (nominal values times the true factors)."""
        return self.vehicle.scaled(self.plant.true_factors)


# --- mapping <-> records ------------------------------------------------------------------


def from_mapping(cls: type[T], data: Mapping[str, Any], path: str = '') -> T:
    """Build record ``cls`` from a nested mapping, refusing unknown keys.

    A nested mapping is laid over the defaults of its field (a partial ``rear_tire`` keeps
    the rear tire's other values, not TireParams's).

    Raises
    ------
    ConfigError
        On an unknown key (naming the closest known one), a wrong type or an out-of-range
        value; the message names the dotted parameter path.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f'{path or "configuration"} must be a mapping, got {data!r}')
    fields = _fields(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        import difflib

        names = ', '.join(f'{path}{k}' for k in unknown)
        guess = difflib.get_close_matches(str(unknown[0]), list(fields), n=1, cutoff=0.6)
        hint = f' did you mean {path}{guess[0]}?' if guess else ''
        raise ConfigError(
            f'unknown parameter(s) {names};{hint} known: {", ".join(path + k for k in fields)}'
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        if f.metadata.get('record'):
            if not isinstance(value, Mapping):
                raise ConfigError(f'{path}{name} must be a mapping, got {value!r}')
            base = _default_record(f)
            merged = {**to_mapping(base), **value}
            kwargs[name] = from_mapping(type(base), merged, f'{path}{name}.')
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except FieldError as err:
        raise ConfigError(f'{path}{err.field} {err.detail}') from err
    except ConfigError as err:
        raise ConfigError(f'{path.rstrip(".")}: {err}' if path else str(err)) from err


def to_mapping(record: Any) -> dict[str, Any]:
    """Nested plain-dict form of a record (inverse of :func:`from_mapping`)."""
    out: dict[str, Any] = {}
    for f in attrs.fields(type(record)):
        value = getattr(record, f.name)
        out[f.name] = to_mapping(value) if attrs.has(type(value)) else value
    return out


def flatten(mapping: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Dotted-name form of a nested mapping (the ROS parameter names)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Nested form of a dotted-name mapping."""
    out: dict[str, Any] = {}
    for dotted, value in flat.items():
        node = out
        *parents, leaf = dotted.split('.')
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def parameter_specs(
    cls: type = Config, prefix: str = ''
) -> list[tuple[str, ParamValue, FieldMeta]]:
    """Flat list of ``(dotted_name, default, metadata)`` for every leaf field of ``cls``.

    The ROS nodes turn this into declared parameters with descriptors; config/schema.json
    and doc/parameters.md are made from it.
    """
    return _specs(cls, prefix, to_mapping(cls()))


def _specs(
    cls: type, prefix: str, defaults: Mapping[str, Any]
) -> list[tuple[str, ParamValue, FieldMeta]]:
    specs: list[tuple[str, ParamValue, FieldMeta]] = []
    for name, f in _fields(cls).items():
        meta = field_metadata(cls, name)
        if meta.get('record'):
            for leaf, default, sub in _specs(
                type(_default_record(f)), f'{prefix}{name}.', defaults[name]
            ):
                if meta.get('source'):
                    sub = sub.copy()
                    sub['source'] = meta['source']
                specs.append((leaf, default, sub))
        else:
            specs.append((f'{prefix}{name}', defaults[name], meta))
    return specs


def record_docs(cls: type = Config, prefix: str = '') -> list[tuple[str, str, str]]:
    """``(dotted_name, record class name, description)`` of every nested record of ``cls``."""
    out: list[tuple[str, str, str]] = []
    for name, f in _fields(cls).items():
        if f.metadata.get('record'):
            sub = type(_default_record(f))
            out.append((f'{prefix}{name}', sub.__name__, f.metadata.get('doc', '')))
            out.extend(record_docs(sub, f'{prefix}{name}.'))
    return out


def read_parameter_file(path: str | pathlib.Path) -> dict[str, Any]:
    """Return the shared ``ros__parameters`` mapping of a ROS 2 parameter file.

    Raises
    ------
    ConfigError
        If the file is missing, is not YAML, or has no ``/**: ros__parameters:`` section.
    """
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as err:
        raise ConfigError(f'cannot read configuration file {p}: {err.strerror}') from err
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as err:
        raise ConfigError(yaml_error_line(p, err)) from err
    if (
        not isinstance(doc, Mapping)
        or not isinstance(doc.get(SHARED_SECTION), Mapping)
        or not isinstance(doc[SHARED_SECTION].get('ros__parameters'), Mapping)
    ):
        raise ConfigError(f"{p} has no '/**: ros__parameters:' section")
    params = dict(doc[SHARED_SECTION]['ros__parameters'])
    params.pop('use_sim_time', None)
    return params


def node_sections(path: str | pathlib.Path) -> dict[str, dict[str, Any]]:
    """The node-specific sections of a ROS 2 parameter file: ``{node: ros__parameters}``
    (every section but the shared ``/**``)."""
    doc = load_yaml(pathlib.Path(path).read_text(encoding='utf-8')) or {}
    out: dict[str, dict[str, Any]] = {}
    for key, section in doc.items():
        if key != SHARED_SECTION and isinstance(section, Mapping):
            out[str(key).lstrip('/')] = dict(section.get('ros__parameters') or {})
    return out


def write_parameter_file(
    path: str | pathlib.Path,
    cfg: 'Config',
    nodes: Mapping[str, Mapping[str, Any]] | None = None,
    header: str = '',
) -> pathlib.Path:
    """Write ``cfg`` as a ROS 2 parameter file: every parameter in the shared ``/**`` section
    (explicit values, as every node of a run must see them), then node sections.

    ``header`` becomes leading comment lines.
    """
    p = pathlib.Path(path)
    doc: dict[str, Any] = {SHARED_SECTION: {'ros__parameters': to_mapping(cfg)}}
    for node, params in (nodes or {}).items():
        doc[node] = {'ros__parameters': dict(params)}
    text = ''.join(f'# {line}\n' for line in header.splitlines())
    text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding='utf-8')
    return p


def parameter_names() -> list[str]:
    """Every dotted parameter name of :class:`Config`."""
    return [name for name, _, _ in parameter_specs()]


def check_override_names(overrides: Mapping[str, Any], source: str) -> None:
    """Refuse an override whose name is not a parameter, naming ``source`` and the closest
    parameter name.

    Raises
    ------
    ConfigError
        ``"<source>: unknown parameter NAME; did you mean X?"``.
    """
    import difflib

    known = parameter_names()
    for name in overrides:
        if name not in known:
            guess = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            hint = f'; did you mean {guess[0]}?' if guess else ''
            raise ConfigError(f'{source}: unknown parameter {name}{hint}')


def _resolve_paths(cfg: Config, base_dir: pathlib.Path) -> Config:
    """Profile files named relative to ``base_dir`` (the configuration file's folder)."""

    def resolve(name: str) -> str:
        p = pathlib.Path(name)
        return str(p if p.is_absolute() else (base_dir / p).resolve())

    if cfg.maneuver.kind == 'csv' and cfg.maneuver.csv_path:
        cfg = attrs.evolve(
            cfg, maneuver=attrs.evolve(cfg.maneuver, csv_path=resolve(cfg.maneuver.csv_path))
        )
    if cfg.scenario.speed_profile == 'csv' and cfg.scenario.speed_csv_path:
        cfg = attrs.evolve(
            cfg,
            scenario=attrs.evolve(
                cfg.scenario, speed_csv_path=resolve(cfg.scenario.speed_csv_path)
            ),
        )
    return cfg


def load_config(
    path: str | pathlib.Path,
    overrides: Mapping[str, Any] | None = None,
    overrides_source: str = 'command line (--set)',
) -> Config:
    """Load and validate a configuration file, then apply dotted-name ``overrides``.

    The file is checked on its own first, so an error names the file when the file is wrong
    and ``overrides_source`` when an override is (an unknown name, a bad value).

    Raises
    ------
    ConfigError
        Naming the file or the overrides' source, and the offending parameter.
    """
    params = read_parameter_file(path)
    try:
        cfg = from_mapping(Config, params)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from err
    if overrides:
        check_override_names(overrides, overrides_source)
        try:
            cfg = from_mapping(Config, unflatten({**flatten(params), **overrides}))
        except ConfigError as err:
            raise ConfigError(f'{overrides_source}: {err}') from err
    return _resolve_paths(cfg, pathlib.Path(path).resolve().parent)


def with_overrides(cfg: Config, overrides: Mapping[str, Any]) -> Config:
    """Return ``cfg`` with dotted-name overrides applied and validated."""
    flat = {**flatten(to_mapping(cfg)), **overrides}
    return from_mapping(Config, unflatten(flat))
