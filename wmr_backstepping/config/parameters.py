"""
Parameter specifications, free of ROS.

A :class:`ParamSpec` names one parameter, its default (whose type is the ROS type), its
description with unit, its bounds and extra checks. The nodes declare them with
descriptors (``nodes/parameters.py``); the pure simulator reads the same YAML parameter files
through :func:`node_parameters`, so a scenario file means the same thing in both.
"""

import dataclasses
from dataclasses import dataclass
from difflib import get_close_matches
import math
import re
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

Checker = Callable[[Any], Optional[str]]


class ConfigError(Exception):
    """A parameter value that cannot be used; the message names it and says why."""


def ros_kind(value: Any) -> str:
    """
    Name the ROS parameter type that a default value implies.

    :param value: a default value
    :returns: 'bool', 'integer', 'double', 'string' or '<scalar>_array'
    """
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(item, str) for item in value):
            return 'string_array'
        if value and all(isinstance(item, int) and not isinstance(item, bool) for item in value):
            return 'integer_array'
        return 'double_array'
    raise TypeError('unsupported parameter default {!r}'.format(value))


@dataclass(frozen=True)
class ParamSpec:
    """
    One declared parameter.

    :param name: parameter name
    :param default: default value; its Python type fixes the ROS parameter type
    :param description: what it is, with its unit
    :param min_value: inclusive lower bound of a numeric value (each element of an array)
    :param max_value: inclusive upper bound of a numeric value (each element of an array)
    :param read_only: structural value that cannot change after start-up
    :param choices: allowed values of a string parameter
    :param check: extra check returning a reason when the value is bad, else None
    :param length: required length of an array parameter
    :param kind: the ROS type, where the default does not say it (an empty array)
    """

    name: str
    default: Any
    description: str
    min_value: Optional[float] = None
    max_value: Optional[float] = None
    read_only: bool = False
    choices: Optional[Sequence[str]] = None
    check: Optional[Checker] = None
    length: Optional[int] = None
    kind: Optional[str] = None

    @property
    def ros_type(self) -> str:
        """Return the ROS parameter type ('double', 'string_array', ...)."""
        return self.kind or ros_kind(self.default)

    def validate(self, value: Any) -> Optional[str]:
        """
        Check one value.

        :param value: the proposed value
        :returns: None when acceptable, else the reason
        """
        value = widen(self, value)
        if self.ros_type.endswith('array'):
            if not isinstance(value, (list, tuple)):
                return 'must be a list (got {!r})'.format(value)
            if self.length is not None and len(value) != self.length:
                return 'must have {} elements (got {})'.format(self.length, len(value))
            items = list(value)
        else:
            items = [value]
        element = self.ros_type.replace('_array', '')
        for item in items:
            if not _is_kind(item, element):
                return 'must be {} {} (got {!r})'.format(
                    'an' if element == 'integer' else 'a', element, item)
            if isinstance(item, float) and not math.isfinite(item):
                return 'must be finite (got {})'.format(item)
            if isinstance(item, (int, float)) and not isinstance(item, bool):
                if self.min_value is not None and item < self.min_value:
                    return 'must be >= {} (got {})'.format(self.min_value, item)
                if self.max_value is not None and item > self.max_value:
                    return 'must be <= {} (got {})'.format(self.max_value, item)
        if self.choices is not None and value not in self.choices:
            return 'must be one of {} (got {!r})'.format(', '.join(self.choices), value)
        if self.check is not None:
            return self.check(value)
        return None


def _is_kind(value: Any, kind: str) -> bool:
    """Tell whether a (widened) value has the ROS type ``kind`` (bool is no number)."""
    if kind == 'double':
        return isinstance(value, float)
    if kind == 'integer':
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, {'bool': bool, 'string': str}.get(kind, object))


def widen(spec: ParamSpec, value: Any) -> Any:
    """
    Return ``value`` with integers widened to float where a double (array) is declared.

    ``radius: 2`` means 2.0 in every tool: the nodes, ``simulate`` and ``wmr_launch`` agree.

    :param spec: the parameter
    :param value: the value given
    :returns: the value, as the spec's type where an integer was written
    """
    kind = spec.ros_type
    if kind == 'double' and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == 'double_array' and isinstance(value, (list, tuple)):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                for v in value]
    return value


def refuse_renamed(names: Iterable[str], renamed: Mapping[str, str]) -> None:
    """
    Refuse the first old parameter name among ``names``, naming its replacement.

    :param names: parameter names given (e.g. in a parameter file)
    :param renamed: old name -> the name that replaced it
    :raises ConfigError: one of ``names`` is an old name
    """
    for name in sorted(names):
        if name in renamed:
            raise ConfigError('parameter {!r} was renamed: use {}'.format(name, renamed[name]))


def check_names(specs: Iterable[ParamSpec], names: Iterable[str],
                renamed: Optional[Mapping[str, str]] = None) -> None:
    """
    Refuse parameter names that the specs do not declare, naming the closest known one.

    :param specs: the parameters
    :param names: names given (e.g. in a node's own section of a parameter file)
    :param renamed: old name -> new name, refused with the new name
    :raises ConfigError: an old or unknown name
    """
    known = sorted(spec.name for spec in specs)
    # rclpy declares its own (use_sim_time, the QoS overrides of each endpoint).
    unknown = sorted(name for name in set(names) - set(known)
                     if name not in BUILT_IN and not name.startswith(BUILT_IN_PREFIXES))
    refuse_renamed(unknown, renamed or {})
    if unknown:
        hints = ['{}{}'.format(name, ''.join(' (did you mean {}?)'.format(close)
                                             for close in get_close_matches(name, known, 1)))
                 for name in unknown]
        raise ConfigError('unknown parameter(s): {}'.format(', '.join(hints)))


def resolve(specs: Iterable[ParamSpec], overrides: Mapping[str, Any],
            strict: bool = True, renamed: Optional[Mapping[str, str]] = None
            ) -> Dict[str, Any]:
    """
    Merge overrides into the defaults and validate every value.

    :param specs: the parameters
    :param overrides: name -> value, e.g. from a parameter file
    :param strict: refuse names that are not declared (else they are ignored)
    :param renamed: old name -> new name, always refused with the new name
    :returns: name -> value for every spec
    :raises ConfigError: a refused value, an old name or (strict) an unknown name
    """
    specs = list(specs)
    known = {spec.name for spec in specs}
    refuse_renamed(set(overrides) - known, renamed or {})
    if strict:
        check_names(specs, overrides)
    values = {}
    for spec in specs:
        value = widen(spec, overrides.get(spec.name, spec.default))
        reason = spec.validate(value)
        if reason is not None:
            raise ConfigError('parameter {!r} {}'.format(spec.name, reason))
        values[spec.name] = value
    return values


def node_parameters(document: Mapping[str, Any], node_name: str,
                    wildcards: bool = True) -> Dict[str, Any]:
    """
    Extract one node's parameters from a ROS 2 parameter file document.

    The node is at the root (``/node_name``). Every section whose key matches it with rcl's
    wildcards (:func:`section_matches`: ``/**``, ``/*``, ``/**/name``, ``name``, ``/name``)
    applies in the order of the file, a later one overriding an earlier one, as rcl does.

    :param document: the parsed YAML
    :param node_name: node name, without namespace
    :param wildcards: include the sections for every node (``/**``, ``/*``); else only
        those naming the node
    :returns: parameter name -> value
    :raises ConfigError: the document is not a ROS 2 parameter file
    """
    if not isinstance(document, Mapping):
        raise ConfigError('a parameter file must map node names to ros__parameters')
    merged: Dict[str, Any] = {}
    for key, section in document.items():
        if not section_matches(str(key), '/' + node_name):
            continue
        if not wildcards and not names_node(str(key), node_name):
            continue
        if not isinstance(section, Mapping) or 'ros__parameters' not in section:
            raise ConfigError('section {!r} has no ros__parameters'.format(key))
        params = section['ros__parameters'] or {}
        if not isinstance(params, Mapping):
            raise ConfigError('ros__parameters of {!r} must be a mapping'.format(key))
        merged.update(flatten(params))
    return merged


def flatten(params: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    """
    Flatten nested parameter mappings into dotted names, as rcl reads a parameter file.

    :param params: ``{'linear': {'x': {'max_velocity': 0.5}}}``
    :param prefix: name prefix of this level
    :returns: ``{'linear.x.max_velocity': 0.5}``
    """
    flat: Dict[str, Any] = {}
    for name, value in params.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, prefix + str(name) + '.'))
        else:
            flat[prefix + str(name)] = value
    return flat


#: Parameters every rclpy node may be given besides its declared ones.
BUILT_IN = ('use_sim_time', 'start_type_description_service')
BUILT_IN_PREFIXES = ('qos_overrides.',)


def field_default(cls: type, name: str) -> Any:
    """
    Return a core dataclass field's default as a parameter's default (a tuple as a list).

    A parameter that configures a field of a core object takes its default from there: the
    default is written once, in the core.
    """
    value = next(field for field in dataclasses.fields(cls) if field.name == name).default
    if value is dataclasses.MISSING:
        raise ValueError('{}.{} has no default'.format(cls.__name__, name))
    return list(value) if isinstance(value, tuple) else value


def build_from(cls: type, values: Mapping[str, Any]) -> Any:
    """
    Build a core dataclass from the checked parameter values of its fields' names.

    :param cls: the dataclass; every field is a parameter of the same name
    :param values: parameter name -> value (arrays as lists, given as tuples)
    :returns: the object (its own checks refuse a bad combination with ValueError)
    """
    return cls(**{field.name: tuple(values[field.name]) if isinstance(values[field.name], list)
                  else values[field.name] for field in dataclasses.fields(cls)})


def merge_documents(documents: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    Return parameter files as rcl applies them in order: a later file's value wins.

    rcl merges a section key it has seen into that section's place, key by key, and appends
    a new one; which sections then apply to a node, and in which order, is
    :func:`section_matches`' and :func:`node_parameters`' part.

    :param documents: the parsed files, first to last
    :returns: one document, each section's ``ros__parameters`` merged name by name
        (nested mappings too)
    """
    merged: Dict[str, Any] = {}
    for document in documents:
        for key, section in document.items():
            values = section.get('ros__parameters') if isinstance(section, dict) else None
            before = merged.get(key)
            if isinstance(values, dict) and isinstance(before, dict):
                merged[key] = {'ros__parameters': _merged(before.get('ros__parameters') or {},
                                                          values)}
            else:
                merged[key] = section
    return merged


def _merged(before: Mapping[str, Any], values: Mapping[str, Any]) -> Dict[str, Any]:
    # rcl names a nested value by its path: a later file's `qos_overrides: {/cmd_vel: ...}`
    # changes those names only, not the earlier file's other overrides.
    combined = dict(before)
    for name, value in values.items():
        if isinstance(value, Mapping) and isinstance(combined.get(name), Mapping):
            combined[name] = _merged(combined[name], value)
        else:
            combined[name] = value
    return combined


def overrides_document(overrides: Mapping[str, Mapping[str, Any]]) -> Dict[str, Any]:
    """
    Return values given per node (``--set``) as the parameter file that carries them.

    :param overrides: node -> parameter -> value, each under the node's name
    """
    return {node: {'ros__parameters': dict(values)} for node, values in overrides.items()}


def names_node(key: str, node_name: str) -> bool:
    """
    Tell whether a section is a root node's own (``/**/name``, ``/name``, ``name``).

    :param key: the section key
    :param node_name: node name, without namespace
    :returns: True when the section configures ``/node_name`` and names it (no wildcard
        for every node, no other namespace)
    """
    return section_matches(key, '/' + node_name) and \
        key.rstrip('/').rsplit('/', 1)[-1] == node_name


def section_matches(key: str, fully_qualified_name: str) -> bool:
    """
    Tell whether a parameter file section applies to a node, with rcl's wildcards.

    ``*`` stands for one name segment, ``**`` for any number of them; a key without a
    leading slash is taken from the root (``sim_plant`` is ``/sim_plant``).

    :param key: the section key (``/**``, ``/**/sim_plant``, ``/robot1/sim_plant``)
    :param fully_qualified_name: the node's namespace and name, ``/robot1/sim_plant``
    :returns: True when the section configures that node
    """
    pattern = ''
    for segment in key.strip('/').split('/'):
        if segment == '**':
            pattern += '(/[^/]+)*'
        elif segment == '*':
            pattern += '/[^/]+'
        else:
            pattern += '/' + re.escape(segment)
    return re.fullmatch(pattern, fully_qualified_name) is not None


def ros_argument_sources(argv: Sequence[str]) -> Tuple[List[str], List[str]]:
    """
    Return the parameter files and the ``-p`` assignments of a command line's ROS arguments.

    :param argv: the command line (``... --ros-args -p a:=1 --params-file f.yaml``)
    :returns: (parameter files, assignments ``[node:]name:=value``) in order
    """
    files, assignments = [], []
    inside = False
    tokens = list(argv)
    index = 0
    while index < len(tokens):
        token = tokens[index]
        if token == '--ros-args':
            inside = True
        elif token == '--':
            inside = False
        elif inside and token in ('-p', '--param', '--params-file') and \
                index + 1 < len(tokens):
            (files if token == '--params-file' else assignments).append(tokens[index + 1])
            index += 1
        index += 1
    return files, assignments


def own_parameter_names(documents: Iterable[Mapping[str, Any]], assignments: Iterable[str],
                        fully_qualified_name: str, built_in: bool = False) -> List[str]:
    """
    Return the parameter names a node is given as its own (not through ``/**``).

    A section whose key names the node (``sim_plant``, ``/**/sim_plant``, ``/robot1/*``
    does not) and a ``-p`` assignment for all nodes or for this one are its own: a name
    there that the node does not declare is a typo. A wildcard section configures several
    nodes, each taking what it declares.

    :param documents: parsed parameter files
    :param assignments: ``[node:]name:=value`` of the command line
    :param fully_qualified_name: the node's namespace and name
    :param built_in: return only the names rclpy declares itself (``use_sim_time``,
        ``qos_overrides.*``) instead of only the others
    :returns: the names, sorted
    """
    node_name = fully_qualified_name.rsplit('/', 1)[-1]
    names = set()
    for document in documents:
        if not isinstance(document, Mapping):
            continue
        for key, section in document.items():
            key = str(key)
            if key.rstrip('/').rsplit('/', 1)[-1] != node_name or \
                    not section_matches(key, fully_qualified_name):
                continue
            if isinstance(section, Mapping) and isinstance(section.get('ros__parameters'),
                                                           Mapping):
                names.update(flatten(section['ros__parameters']))
    for assignment in assignments:
        name = assignment.split(':=', 1)[0]
        if ':' in name:
            target, name = name.split(':', 1)
            if target != node_name:
                continue
        names.add(name)
    return sorted(name for name in names
                  if (name in BUILT_IN or name.startswith(BUILT_IN_PREFIXES)) == built_in)


def check_qos_overrides(given: Iterable[str], declared: Iterable[str], node: str) -> None:
    """
    Refuse ``qos_overrides.*`` names given to a node as its own that it does not declare.

    rclpy declares ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` for each
    endpoint created with overriding options, ``<topic>`` fully resolved (namespace
    included); an override of any other name configures nothing.

    :param given: the node's own parameter names (:func:`own_parameter_names`)
    :param declared: the QoS parameter names the node declared
    :param node: the node's fully qualified name, for the message
    :raises ConfigError: a given name that is not declared, with the closest declared one
    """
    declared = sorted(declared)
    unknown = sorted(name for name in given
                     if name.startswith(BUILT_IN_PREFIXES) and name not in declared)
    if not unknown:
        return
    hints = ['{}{}'.format(name, ''.join(' (did you mean {}?)'.format(close)
                                         for close in get_close_matches(name, declared, 1)))
             for name in unknown]
    ends = sorted({name.rsplit('.', 1)[0] for name in declared})
    raise ConfigError('{}: QoS override(s) of no endpoint of this node: {} ({}; topics are '
                      'fully resolved, namespace included)'.format(
                          node, ', '.join(hints),
                          'it overrides only ' + ', '.join(ends) if ends
                          else 'none of its endpoints takes overrides'))
