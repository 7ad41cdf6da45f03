"""
Declared parameters of the package's nodes: descriptors, start-up checks, on-set refusals.

Every node lists its parameters as :class:`ParamSpec` values (``config/specs.py``);
:func:`declare_parameters` declares them with a full ``ParameterDescriptor`` (description,
range, read-only), checks the start-up values and installs the on-set callback that refuses
a bad change with a reason.
"""

import sys
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from wmr_backstepping.config.parameters import (
    check_names, ConfigError, own_parameter_names, ParamSpec, refuse_renamed,
    ros_argument_sources, widen)
from wmr_backstepping.config.specs import RENAMED
import yaml

#: Exit status of a node refused at start-up (bad parameter or parameter file).
EXIT_CONFIG_ERROR = 2


_ROS_TYPES = {
    'bool': ParameterType.PARAMETER_BOOL,
    'integer': ParameterType.PARAMETER_INTEGER,
    'double': ParameterType.PARAMETER_DOUBLE,
    'string': ParameterType.PARAMETER_STRING,
    'string_array': ParameterType.PARAMETER_STRING_ARRAY,
    'integer_array': ParameterType.PARAMETER_INTEGER_ARRAY,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """
    Build the ``ParameterDescriptor`` advertised for a parameter.

    :param spec: the parameter
    :returns: its descriptor, with range and read-only flag
    """
    ros_type = _ROS_TYPES[spec.ros_type]
    constraints = 'one of: ' + ', '.join(spec.choices) if spec.choices else ''
    result = ParameterDescriptor(
        name=spec.name, type=ros_type, description=spec.description,
        additional_constraints=constraints, read_only=spec.read_only)
    # Ranges are advertised for tools (ros2 param describe). rclpy checks them before the
    # on-set callback, so an out-of-range `param set` is refused with rclpy's reason
    # (parameter, Min, Max, value); start-up values and every other check are ours.
    low = -sys.float_info.max if spec.min_value is None else spec.min_value
    high = sys.float_info.max if spec.max_value is None else spec.max_value
    if spec.min_value is None and spec.max_value is None:
        return result
    if ros_type == ParameterType.PARAMETER_DOUBLE:
        result.floating_point_range = [
            FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    elif ros_type == ParameterType.PARAMETER_INTEGER:
        result.integer_range = [IntegerRange(
            from_value=int(max(low, -2 ** 62)), to_value=int(min(high, 2 ** 62)), step=0)]
    return result


def _to_python(value: Any) -> Any:
    """Turn array parameter values (array.array, numpy) into plain lists."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    return list(value)


class Params:
    """
    The current values of a node's declared parameters, kept up to date.

    :param values: parameter name -> value
    """

    def __init__(self, values: Dict[str, Any]) -> None:
        self._values = dict(values)

    def __getitem__(self, name: str) -> Any:
        """Return the current value of a parameter."""
        return self._values[name]

    def as_dict(self) -> Dict[str, Any]:
        """Return a copy of all current values."""
        return dict(self._values)

    def update(self, values: Dict[str, Any]) -> None:
        """
        Record accepted changes.

        :param values: parameter name -> new value
        """
        self._values.update(values)


def declare_parameters(
        node: Node, specs: Iterable[ParamSpec],
        cross_check: Optional[Callable[[Dict[str, Any]], Optional[str]]] = None,
        on_change: Optional[Callable[[Dict[str, Any]], None]] = None) -> Params:
    """
    Declare, validate and watch a node's parameters.

    :param node: the node
    :param specs: the parameters
    :param cross_check: check of a whole set of values (e.g. a gain/rate pair), returning a
        reason when the combination is refused
    :param on_change: called with the changed values once a change is accepted
    :returns: the live parameter values
    :raises ConfigError: a start-up value is refused (message names the parameter)
    """
    specs = {spec.name: spec for spec in specs}
    # A file or command line still using an old name would silently configure nothing.
    refuse_renamed(set(_overrides(node)) - set(specs), RENAMED)
    # So would a typo in the node's own section or a -p for it (a /** section is shared).
    check_names(specs.values(), own_names(node), RENAMED)
    _widen_overrides(node, specs)
    values = {}
    for spec in specs.values():
        try:
            value = _declare(node, spec)
        except Exception as exc:  # wrong type or value in a parameter file
            raise ConfigError('parameter {!r}: {}'.format(spec.name, one_line(exc))) from None
        reason = spec.validate(value)
        if reason is not None:
            raise ConfigError('parameter {!r} {}'.format(spec.name, reason))
        values[spec.name] = value
    if cross_check is not None:
        reason = cross_check(dict(values))
        if reason is not None:
            raise ConfigError(reason)
    params = Params(values)

    def pre_set(parameters: List[Parameter]) -> List[Parameter]:
        # `ros2 param set /node radius 2` means 2.0, as in a parameter file.
        return [_widened(parameter, specs.get(parameter.name)) for parameter in parameters]

    def on_set(parameters: List[Parameter]) -> SetParametersResult:
        proposed = params.as_dict()
        for parameter in parameters:
            spec = specs.get(parameter.name)
            if spec is None:
                continue
            value = _to_python(parameter.value)
            reason = spec.validate(value)
            if reason is not None:
                return SetParametersResult(
                    successful=False, reason='{} {}'.format(parameter.name, reason))
            proposed[parameter.name] = value
        if cross_check is not None:
            reason = cross_check(proposed)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def post_set(parameters: List[Parameter]) -> None:
        changed = {p.name: _to_python(p.value) for p in parameters if p.name in specs}
        params.update(changed)
        if on_change is not None and changed:
            on_change(changed)

    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    return params


def _overrides(node: Node) -> List[str]:
    """Return the parameter names given to a node (parameter files, command line)."""
    # rclpy keeps them here until declared; it has no public accessor in Jazzy.
    return list(getattr(node, '_parameter_overrides', {}))


def own_names(node: Node, argv: Optional[Sequence[str]] = None,
              built_in: bool = False) -> List[str]:
    """
    Return the parameter names the node's command line gives it as its own.

    Its own: those in parameter-file sections that name the node (not ``/**``) and in
    ``-p`` assignments. A file that cannot be read is rcl's to report, not counted here.

    :param node: the node (its fully qualified name picks the sections)
    :param argv: the process's command line, ``sys.argv`` when None
    :param built_in: only the names rclpy declares itself (``qos_overrides.*``), instead of
        only the others
    :returns: the names
    """
    files, assignments = ros_argument_sources(sys.argv if argv is None else argv)
    documents = []
    for path in files:
        try:
            with open(path, encoding='utf-8') as stream:
                documents.append(yaml.safe_load(stream))
        except (OSError, yaml.YAMLError):
            continue
    return own_parameter_names(documents, assignments, node.get_fully_qualified_name(),
                               built_in)


def _widened(parameter: Parameter, spec: Optional[ParamSpec]) -> Parameter:
    """Return the parameter as a double (array) where the spec declares one."""
    if spec is None or spec.ros_type not in ('double', 'double_array') or \
            parameter.type_ not in (Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
        return parameter
    return Parameter(parameter.name, Parameter.Type[spec.ros_type.upper()],
                     widen(spec, _to_python(parameter.value)))


def _widen_overrides(node: Node, specs: Dict[str, ParamSpec]) -> None:
    """Turn integer start-up values of double parameters into doubles, as simulate does."""
    overrides = getattr(node, '_parameter_overrides', {})  # rclpy's, as in _overrides()
    for name, parameter in list(overrides.items()):
        overrides[name] = _widened(parameter, specs.get(name))


def _declare(node: Node, spec: ParamSpec) -> Any:
    """Declare one parameter and return its value as plain Python."""
    if spec.default == [] and spec.kind is not None:
        # An empty array says no type: declare it typed, then give it its empty default.
        ros_type = Parameter.Type[spec.kind.upper()]
        declared = node.declare_parameter(spec.name, ros_type, descriptor(spec))
        if declared.type_ == Parameter.Type.NOT_SET:
            node.set_parameters([Parameter(spec.name, ros_type, [])])
            return []
        return _to_python(declared.value)
    return _to_python(node.declare_parameter(spec.name, spec.default, descriptor(spec)).value)


def one_line(exc: BaseException) -> str:
    """Return the first non-empty line of an exception's message."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def print_help(name: str, summary: str, specs: Iterable[ParamSpec]) -> None:
    """
    Print an executable's usage and its parameters.

    :param name: executable name
    :param summary: one paragraph on what it does
    :param specs: its parameters
    """
    print('usage: {} [--ros-args -p name:=value ... --params-file FILE]'.format(name))
    print()
    print(summary)
    print()
    print('parameters:')
    for spec in specs:
        flags = ' (read-only)' if spec.read_only else ''
        print('  {} [default {!r}]{}: {}'.format(spec.name, spec.default, flags, spec.description))


def builds(*builders: Callable[[Dict[str, Any]], Any]
           ) -> Callable[[Dict[str, Any]], Optional[str]]:
    """
    Make a ``cross_check`` that tries to build the core objects from a parameter set.

    :param builders: functions of the values that raise ValueError on a bad combination
    :returns: a check returning the first builder's message, or None when all succeed
    """
    def check(values: Dict[str, Any]) -> Optional[str]:
        try:
            for build in builders:
                build(values)
        except ValueError as exc:
            return str(exc)
        return None

    return check
