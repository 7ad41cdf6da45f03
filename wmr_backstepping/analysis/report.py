"""
Report of a run: one bag analysed into its figures, ``metrics.json`` and ``summary.md``.

A missing topic is named (in the problems returned and in the summary) and whatever does
not need it is still drawn.
"""

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from wmr_backstepping.analysis.figures import draw_figures, FIGURES
from wmr_backstepping.analysis.metrics import compute_metrics, Settings
from wmr_backstepping.analysis.series import read_run
from wmr_backstepping.core.metrics import format_value, LABELS


def summary_text(bag: str, metrics: Dict[str, Any], figures: Sequence[str],
                 problems: Sequence[str]) -> str:
    """
    Write the Markdown summary.

    :param bag: the bag analysed
    :param metrics: metric name -> value
    :param figures: figure files written (relative to the summary)
    :param problems: explanation lines
    :returns: the Markdown text
    """
    lines = ['# Run summary', '', 'Bag: `{}`'.format(bag), '']
    if problems:
        lines += ['## What is missing', ''] + ['- ' + line for line in problems] + ['']
    lines += ['## Metrics', '', '| metric | value | unit |', '|---|---|---|']
    for key, label, unit in LABELS:
        if key in metrics:
            lines.append('| {} | {} | {} |'.format(label, format_value(metrics[key]), unit))
    if 'onset_source' in metrics:
        lines += ['', 'Disturbance onset from: {}.'.format(metrics['onset_source'])]
    if metrics.get('odom_gaps'):
        lines += ['', '## Gaps in odom', '', 'No odometry arrived between (t in s):', '']
        lines += ['- {:.3f} and {:.3f} ({:.2f} s)'.format(start, end, end - start)
                  for start, end in metrics['odom_gaps']]
    if figures:
        lines += ['', '## Figures', '']
        lines += ['![{0}]({1})'.format(Path(name).stem.replace('_', ' '), name)
                  for name in figures]
    return '\n'.join(lines) + '\n'


def json_ready(value: Any) -> Any:
    """
    Make a metric valid JSON: nan and inf become null, numpy scalars plain numbers.

    :param value: the metric
    :returns: the value to dump
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return json_ready(value.item())
    return value


def analyze(bag: Union[str, Path], out: Union[str, Path], settings: Settings,
            figures_dir: Optional[Union[str, Path]] = None) -> Dict[str, Any]:
    """
    Analyse one bag: figures, ``metrics.json`` and ``summary.md``.

    :param bag: bag folder or ``.mcap`` file
    :param out: folder for ``metrics.json`` and ``summary.md`` (created)
    :param settings: offset ``a`` and the fallback onset
    :param figures_dir: folder for the PNGs (``out`` when None)
    :returns: ``metrics``, ``figures`` (paths written), ``problems`` (lines)
    :raises BagError: the path is not a readable bag
    """
    data = read_run(bag)
    out = Path(out)
    figures_path = Path(figures_dir) if figures_dir is not None else out
    out.mkdir(parents=True, exist_ok=True)
    figures_path.mkdir(parents=True, exist_ok=True)
    metrics, derived = compute_metrics(data, settings)
    targets = [figures_path / name for name, _ in FIGURES]
    written: List[Path] = []
    problems = list(data.problems)
    for (name, needs), target, drawn in zip(FIGURES, targets,
                                            draw_figures(targets, data, settings, derived)):
        if drawn:
            written.append(target)
        else:
            problems.append('{} not drawn: it needs {}'.format(name, needs))
    if 'rms_after' not in metrics:
        problems.append('no distance-error metrics: they need odom and reference')
    metrics['topics'] = dict(data.topics)
    metrics['problems'] = problems
    with open(out / 'metrics.json', 'w', encoding='utf-8') as stream:
        json.dump({key: json_ready(value) for key, value in metrics.items()}, stream,
                  indent=2)
    relative = [str(Path(path).resolve().relative_to(out.resolve()))
                if Path(path).resolve().is_relative_to(out.resolve()) else str(path)
                for path in written]
    (out / 'summary.md').write_text(summary_text(str(bag), metrics, relative, problems),
                                    encoding='utf-8')
    return {'metrics': metrics, 'figures': written, 'problems': problems}
