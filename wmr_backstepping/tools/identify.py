"""
Identify the robot's dynamic model from a recording: ``identify BAG [--out FILE.yaml] ...``.

Reads ``cmd_vel`` and ``odom`` of a rosbag2 MCAP bag (ours or one written by ``ros2 bag
record``, e.g. of an excitation run), identifies th1..th6 and the dead time with
:mod:`wmr_backstepping.core.identification`, prints them with their standard errors,
the condition numbers and the validation fit, and writes the parameter file the
``dynamic_controller`` loads as it is (``robot: custom``, ``theta``) and a validation
figure (measured against simulated velocities on the held-out part). With ``--base
FILE`` it writes a whole scenario instead: FILE (e.g. ``hardware.yaml``) with the dynamic
controller's ``robot`` and ``theta`` replaced, ready for ``params_file:=`` or
``wmr_launch --params``. No rclpy needed.
"""

import argparse
import copy
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from wmr_backstepping.analysis.figures import new_figure, save_figure
from wmr_backstepping.analysis.series import read_run
from wmr_backstepping.bag.schema import BagError
from wmr_backstepping.config.parameters import ConfigError, section_matches
from wmr_backstepping.config.scenario import read_parameter_file
from wmr_backstepping.core.identification import (
    IdentificationError, IdentificationOptions, IdentificationResult, identify, NAMES,
    render_parameter_file)
import yaml

#: Default output names, next to the bag.
DEFAULT_YAML = 'identified_theta.yaml'
DEFAULT_FIGURE = 'identified_theta.png'


def plot_validation(result: IdentificationResult, path: Path) -> None:
    """
    Draw measured and simulated u and w on the held-out part.

    :param result: the identification
    :param path: PNG to write
    """
    validation = result.validation
    pyplot, figure, axes = new_figure(2)
    rows = (('linear u [m/s]', validation.u, validation.u_sim, result.fit[0]),
            ('angular w [rad/s]', validation.w, validation.w_sim, result.fit[1]))
    for axis, (label, measured, simulated, fit) in zip(axes, rows):
        axis.plot(validation.t, measured, color='tab:gray', linewidth=2.0, alpha=0.8,
                  label='measured (odom)')
        axis.plot(validation.t, simulated, color='tab:blue', linewidth=1.0,
                  label='identified model, fit {:.1f} %'.format(fit))
        axis.set_ylabel(label)
        axis.grid(True, alpha=0.3)
        axis.legend(loc='best', fontsize=9)
    axes[0].set_title('Validation on the held-out {:.0f} s (both low-passed at {:g} Hz), '
                      'dead time {:.1f} ms'.format(
                          validation.t[-1] - validation.t[0], validation.cutoff,
                          1000.0 * result.dead_time))
    axes[-1].set_xlabel('time [s]')
    save_figure(pyplot, figure, path)


def with_identified(document: Dict[str, Any], theta: Sequence[float]) -> Dict[str, Any]:
    """
    Return a scenario document whose dynamic controller believes the identified model.

    Every section that configures ``dynamic_controller`` by name gets ``robot: custom`` and
    ``theta``; without one, a ``/**/dynamic_controller`` section is added.

    :param document: the parsed base parameter file (not changed)
    :param theta: th1..th6
    :returns: the new document, sections in the base's order
    """
    result = copy.deepcopy(document)
    sections = [key for key in result if key.strip('/') != '**' and
                section_matches(key, '/dynamic_controller')]
    for key in sections or ['/**/dynamic_controller']:
        values = result.setdefault(key, {}).setdefault('ros__parameters', {})
        values['robot'] = 'custom'
        values['theta'] = [float(value) for value in theta]
    return result


def render_scenario(result: IdentificationResult, base: str, source: str) -> str:
    """
    Render the base scenario with the identified model, the identification as comments.

    :param result: the identification
    :param base: the base parameter file (path or name in ``config/``)
    :param source: the bag
    :returns: YAML text
    :raises ConfigError: the base file cannot be read
    """
    header = [line for line in render_parameter_file(result, source).splitlines()
              if line.startswith('#')]
    header.append('# base scenario: {} (its comments are not kept)'.format(base))
    document = with_identified(read_parameter_file(base), result.theta)
    return '\n'.join(header) + '\n' + yaml.safe_dump(document, sort_keys=False)


def report(result: IdentificationResult) -> List[str]:
    """
    Return the lines printed for an identification.

    :param result: the identification
    :returns: text lines
    """
    lines = ['identified theta +- standard error s^2 (X^T X)^-1, and Newey-West (for the '
             'correlated filtered residuals; the more honest of the two):']
    for name, value, error, robust in zip(NAMES, result.theta, result.std_errors,
                                          result.robust_errors):
        lines.append('  {} = {: .6g} +- {:.2g} (Newey-West +- {:.2g})'.format(
            name, value, error, robust))
    lines.append('condition numbers: u equation {:.3g}, w equation {:.3g}'.format(
        *result.condition))
    lines.append('dead time: {:.4g} s ({:.2f} samples of {:g} s)'.format(
        result.dead_time, result.dead_time_samples, result.sample_period))
    lines.append('validation fit on the held-out {} samples (low-passed at {:g} Hz): u {:.1f} '
                 '%, w {:.1f} %'.format(result.samples[1], result.validation.cutoff,
                                        result.fit[0], result.fit[1]))
    return lines


def main(argv: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param argv: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when identified and written, 2 for an unreadable bag, missing topics, a
        refused recording or an unwritable output
    """
    parser = argparse.ArgumentParser(prog='identify', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag folder or .mcap file with cmd_vel and odom')
    parser.add_argument('--out', metavar='FILE.yaml',
                        help='parameter file to write (default: {} next to the bag)'.format(
                            DEFAULT_YAML))
    parser.add_argument('--figure', metavar='FILE.png',
                        help='validation figure PNG (default: {} next to the bag)'.format(
                            DEFAULT_FIGURE))
    parser.add_argument('--base', metavar='FILE.yaml',
                        help='write this scenario file (path or name in config/, e.g. '
                        'hardware.yaml) with the identified model in its dynamic_controller '
                        'section, instead of that section alone')
    defaults = IdentificationOptions()
    parser.add_argument('--validation-fraction', type=float, metavar='F',
                        default=defaults.validation_fraction,
                        help='held-out last part for validation (default: %(default)s)')
    parser.add_argument('--max-delay', type=float, default=defaults.max_delay,
                        metavar='S',
                        help='largest dead time searched [s] (default: %(default)s)')
    parser.add_argument('--filter-bandwidth', type=float, default=defaults.filter_bandwidth,
                        metavar='RAD_S', help='state-variable filter bandwidth lambda [rad/s] '
                        '(default: %(default)s)')
    parser.add_argument('--cutoff', type=float, default=defaults.validation_cutoff,
                        metavar='HZ', help='zero-phase low-pass of every signal before the '
                        'filters, and of measured and simulated velocities before the fit '
                        '[Hz] (default: %(default)s)')
    options = parser.parse_args(argv)
    bag = Path(options.bag)
    out = Path(options.out) if options.out else bag.parent / DEFAULT_YAML
    figure = Path(options.figure) if options.figure else bag.parent / DEFAULT_FIGURE
    try:
        settings = IdentificationOptions(
            validation_fraction=options.validation_fraction, max_delay=options.max_delay,
            filter_bandwidth=options.filter_bandwidth, prefilter_cutoff=options.cutoff,
            validation_cutoff=options.cutoff)
    except ValueError as exc:
        print('identify: error: {}'.format(exc), file=sys.stderr)
        return 2
    if options.base:
        try:
            read_parameter_file(options.base)  # refused now, not after the identification
        except ConfigError as exc:
            print('identify: error: --base: {}'.format(exc), file=sys.stderr)
            return 2
    try:
        data = read_run(bag)
    except (BagError, OSError) as exc:
        print('identify: error: {}'.format(exc), file=sys.stderr)
        return 2
    missing = [name for name in ('cmd_vel', 'odom') if not data.has(name)]
    if missing:
        why = [line for line in data.problems if any(name in line for name in missing)]
        print('identify: error: the bag has no {} messages, identification needs cmd_vel '
              'and odom{}'.format(' and no '.join(missing),
                                  ' ({})'.format('; '.join(why)) if why else ''),
              file=sys.stderr)
        return 2
    commands, odom = data.series['cmd_vel'], data.series['odom']
    try:
        result = identify(commands['t'], commands['u_ref'], commands['w_ref'], odom['t'],
                          odom['u'], odom['w'], settings)
    except IdentificationError as exc:
        print('identify: error: {}'.format(exc), file=sys.stderr)
        return 2
    for line in report(result):
        print(line)
    for note in result.notes:
        print('identify: note: {}'.format(note), file=sys.stderr)
    try:
        text = render_scenario(result, options.base, str(bag)) if options.base else \
            render_parameter_file(result, str(bag))
        out.write_text(text, encoding='utf-8')
        if np.all(np.isfinite(result.validation.u_sim)) and \
                np.all(np.isfinite(result.validation.w_sim)):
            plot_validation(result, figure)
            print('wrote {} and {}'.format(out, figure))
        else:
            print('identify: the identified model diverges in validation: no figure',
                  file=sys.stderr)
            print('wrote {}'.format(out))
    except OSError as exc:
        print('identify: error: cannot write {}: {}'.format(
            exc.filename or out, exc.strerror or exc), file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
