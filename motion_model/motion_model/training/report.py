"""
The training report: one self-contained HTML file (pictures embedded) plus the PNG files.

Per phase it shows what the paper's section III shows and a little more: the demonstrations
with the curves the model regenerates for their conditions, the regression hyperplanes as in the
paper's Fig. 2 (a coefficient against two conditions, the fitted plane through the others' mean),
Q-Q plots of the regression residuals with their Lilliefors p-values, the coefficient table with
95 % intervals and F-tests, the jackknife ratios, the leave-one-out errors, the model's 95 %
predictive band on left-out demonstrations with its coverage, the chosen N, and the excluded
demonstrations with the reason (and, for a task file from ``motion-model learn-segmentation``,
the learned end criteria beside the labelled cycle they came from:
:mod:`~motion_model.training.report_learned`).  A summary says whether the paper's claims
hold on this data: residuals "Gaussian-like", and jackknife deviations "one or two orders of
magnitude" below the estimates (over every entry of F, and over the significant ones, the
paper's "relevant parameters").  Matplotlib runs on the Agg backend: no display is needed.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
import html
import math
import os
import pathlib
import re
from typing import Any, Dict, List, NamedTuple, Sequence, Tuple

import matplotlib
matplotlib.use('Agg')
from matplotlib.collections import LineCollection  # noqa: E402  (after the backend)
import matplotlib.pyplot as plt  # noqa: E402
from motion_model.core import PhaseModel  # noqa: E402
from motion_model.core.basis import evaluate, resample, tau_grid  # noqa: E402
from motion_model.core.phase_model import band_factor  # noqa: E402
from motion_model.core.segmentation.phases import FROM_DEMONSTRATIONS  # noqa: E402
from motion_model.core.statistics import (  # noqa: E402
    CoefficientStatistics, JACKKNIFE_CLAIM_RATIO, leave_one_out_error, LeaveOneOutResult,
    phase_statistics, PhaseStatistics)
from motion_model.training.pipeline import PhaseTraining, TrainingResult  # noqa: E402
from motion_model.training.report_learned import learned_section  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy import stats as scipy_stats  # noqa: E402

__all__ = ['SECTIONS', 'BandCoverage', 'PhaseReport', 'ReportFiles', 'analyse_phase',
           'leave_one_out_band', 'write_report']

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]

#: The sections every phase of the report has (the ids are ``<phase>-<section>``).
SECTIONS = ('summary', 'demonstrations', 'hyperplanes', 'qq', 'coefficients', 'jackknife', 'loo',
            'band', 'harmonics', 'excluded')

_KEPT = '#1f77b4'
_MODEL = '#ff7f0e'
_EXCLUDED = '#d62728'


@dataclass(frozen=True)
class PhaseReport:
    """The numbers of one phase's report.

    Attributes
    ----------
    phase : PhaseTraining
        What training learned.
    statistics : PhaseStatistics
        Section III-C statistics of the kept demonstrations (with the trajectory LOO).
    coefficients : ndarray, shape (n, N + 2, d)
        The kept demonstrations' coefficients P_i.
    residuals : ndarray, shape (n, N + 2, d)
        Regression residuals of the kept demonstrations' coefficients.
    significant_median_ratio : float or None
        Median jackknife ratio over the entries of F with p < alpha (the paper's "relevant
        parameters").
    significant_holds : bool or None
        That median <= :data:`JACKKNIFE_CLAIM_RATIO`.
    n_significant : int
        How many entries that is.
    """

    phase: PhaseTraining
    statistics: PhaseStatistics
    coefficients: FloatArray
    residuals: FloatArray
    significant_median_ratio: float | None
    significant_holds: bool | None
    n_significant: int
    band: 'BandCoverage' | None = None


class BandCoverage(NamedTuple):
    """The predictive band on left-out demonstrations (:func:`leave_one_out_band`).

    Attributes
    ----------
    level : float
        Nominal coverage of the band (0.95).
    tau : ndarray, shape (M,)
        The normalised-time grid [-].
    observed : ndarray, shape (n, M, d)
        Each left-out demonstration on the grid [u].
    mean : ndarray, shape (n, M, d)
        The model's prediction for it, fitted without it [u].
    half_width : ndarray, shape (n, M, d)
        Half-width of its band, ``t_{(1 + level) / 2, dof} std`` [u].
    inside : int
        Samples (of every variable) inside their band, where the band has a width.
    counted : int
        Samples counted (not those where the band is 0 up to rounding: exact start and end
        points).
    """

    level: float
    tau: FloatArray
    observed: FloatArray
    mean: FloatArray
    half_width: FloatArray
    inside: int
    counted: int

    @property
    def coverage(self) -> float:
        """Fraction of the counted held-out samples inside the band (NaN if none)."""
        return self.inside / self.counted if self.counted else math.nan


def leave_one_out_band(demos: Sequence[Tuple[FloatArray, FloatArray]], conditions: FloatArray,
                       template: PhaseModel, level: float = 0.95,
                       n_samples: int = 200) -> BandCoverage:
    """Refit without each demonstration and check it against the model's predictive band.

    Parameters
    ----------
    demos : sequence of (t (m_i,), y (m_i, d))
        The demonstrations [s], [u].
    conditions : ndarray, shape (n, q)
        Their conditions.
    template : PhaseModel
        An unfitted model whose settings (N, ridge, names) every refit copies.
    level : float
        Nominal coverage (default 0.95).
    n_samples : int
        Points of the tau grid compared.

    Returns
    -------
    BandCoverage
    """
    tau = tau_grid(n_samples)
    n = len(demos)
    grids = [resample(t, y, n_samples) for t, y in demos]
    observed = np.array([g.positions for g in grids])
    mean = np.empty_like(observed)
    half = np.empty_like(observed)
    for i in range(n):
        keep = [j for j in range(n) if j != i]
        model = PhaseModel(n_harmonics=template.harmonics_setting, n_samples=template.n_samples,
                           ridge=template.ridge, variable_names=template.variable_names,
                           condition_names=template.condition_names, name=template.name,
                           ridge_groups=template.ridge_groups)
        model.fit([demos[j] for j in keep], conditions[keep])
        prediction = model.predict(conditions[i])
        dof = float(np.min(prediction.dof))
        mean[i] = evaluate(prediction.mean, tau, grids[i].duration)[0]
        half[i] = band_factor(level, dof) * model.positions_std(prediction.covariance, tau)
    # Exact start and end points have a band of 0 (of rounding, sin(k pi), at tau = 1).
    counted = half > 1e-9 * float(half.max())
    inside = int(np.sum((np.abs(observed - mean) <= half) & counted))
    return BandCoverage(level, tau, observed, mean, half, inside, int(counted.sum()))


class ReportFiles(NamedTuple):
    """What :func:`write_report` wrote.

    Attributes
    ----------
    html : pathlib.Path
        The self-contained report.
    images : tuple of pathlib.Path
        The PNG files (the same pictures as embedded).
    summary : tuple of str
        The summary, one line per claim and phase (also printed by ``motion-model train``).
    phases : dict of str to PhaseReport
        The numbers behind the report.
    """

    html: pathlib.Path
    images: Tuple[pathlib.Path, ...]
    summary: Tuple[str, ...]
    phases: Dict[str, PhaseReport]


# -- numbers ---------------------------------------------------------------------------------
def analyse_phase(phase: PhaseTraining, alpha: float = 0.05) -> PhaseReport:
    """Compute the statistics of a trained phase (over its kept demonstrations).

    Parameters
    ----------
    phase : PhaseTraining
        From :class:`~motion_model.training.TrainingResult`.
    alpha : float
        Significance level (the intervals are ``1 - alpha``).

    Returns
    -------
    PhaseReport
    """
    model = phase.model
    coefficients = model.training.coefficients
    if coefficients is None:
        raise ValueError(f"phase '{phase.name}': the model keeps no training coefficients")
    kept = list(phase.kept)
    conditions = model.training.conditions
    demos = [phase.demos[i] for i in kept]
    trajectory_loo: LeaveOneOutResult | None = None
    if len(demos) > len(model.condition_names) + 1:
        trajectory_loo = leave_one_out_error(demos, conditions, template_of(model),
                                             n_samples=model.n_samples)
    stats = phase_statistics(coefficients, conditions, variable_names=model.variable_names,
                             condition_names=model.condition_names, phase=phase.name,
                             alpha=alpha, n_samples=model.n_samples,
                             trajectory_loo=trajectory_loo)
    design = np.hstack([conditions, np.ones((conditions.shape[0], 1))])
    predicted = np.einsum('ijk,nk->nij', model.regression, design)
    residuals = coefficients - predicted
    ratios = [c.jackknife_ratio[k] for c in stats.coefficients
              if not c.exact and c.jackknife_ratio is not None and c.p_value is not None
              for k in range(len(c.terms)) if c.p_value[k] < alpha]
    median = float(np.median(ratios)) if ratios else None
    band = None
    # The band needs residual degrees of freedom in every fold: n - 1 > q + 1.
    if len(demos) > len(model.condition_names) + 2:
        band = leave_one_out_band(demos, conditions, template_of(model), n_samples=model.n_samples)
    return PhaseReport(phase=phase, statistics=stats, coefficients=coefficients,
                       residuals=residuals,
                       significant_median_ratio=median,
                       significant_holds=None if median is None
                       else median <= JACKKNIFE_CLAIM_RATIO,
                       n_significant=len(ratios), band=band)


def template_of(model: PhaseModel) -> PhaseModel:
    """Make an unfitted model with a fitted one's settings (N, M, ridge, names, durations)."""
    return PhaseModel(n_harmonics=model.n_harmonics, n_samples=model.n_samples,
                      ridge=model.ridge, variable_names=model.variable_names,
                      condition_names=model.condition_names,
                      duration_regression=model.duration_coefficients is not None,
                      name=model.name, ridge_groups=model.ridge_groups)


# -- figures ---------------------------------------------------------------------------------
def _save(fig: Any, path: pathlib.Path, dpi: int) -> pathlib.Path:
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _figure_demonstrations(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    phase = report.phase
    model = phase.model
    names = model.variable_names
    kept = set(phase.kept)
    panels = len(names) + (1 if len(names) >= 2 else 0)
    # Per panel and kind of curve, the polylines to draw as one collection (fast to render).
    curves: Dict[str, List[List[FloatArray]]] = {
        kind: [[] for _ in range(panels)] for kind in ('kept', 'model', 'excluded')}

    def add(kind: str, tau: FloatArray, y: FloatArray) -> None:
        for j in range(len(names)):
            curves[kind][j].append(np.column_stack([tau, y[:, j]]))
        if len(names) >= 2:
            curves[kind][-1].append(y[:, :2])
    for i, (t, y) in enumerate(phase.demos):
        if i not in kept:
            add('excluded', t / t[-1], y)
            continue
        add('kept', t / t[-1], y)
        generated = model.generate(phase.conditions[i], duration=float(t[-1]),
                                   times=np.linspace(0.0, float(t[-1]), 100))
        add('model', generated.tau, generated.positions)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.6), squeeze=False)
    styles: Dict[str, Dict[str, Any]] = {
        'kept': {'colors': '0.6', 'linewidths': 0.6, 'zorder': 1},
        'model': {'colors': _MODEL, 'linewidths': 0.6, 'alpha': 0.6, 'zorder': 2},
        'excluded': {'colors': _EXCLUDED, 'linewidths': 1.4, 'zorder': 3}}
    for kind, per_panel in curves.items():
        for j, lines in enumerate(per_panel):
            if lines:
                axes[0][j].add_collection(LineCollection(lines, **styles[kind]))
    for j in range(panels):
        axes[0][j].autoscale_view()
    for j, name in enumerate(names):
        axes[0][j].set_xlabel('tau = t / T')
        axes[0][j].set_ylabel(f'{name} [m]')
        axes[0][j].set_title(f'{name}(tau)')
    if len(names) >= 2:
        axes[0][-1].set_xlabel(f'{names[0]} [m]')
        axes[0][-1].set_ylabel(f'{names[1]} [m]')
        axes[0][-1].set_aspect('equal', adjustable='datalim')
        axes[0][-1].set_title('path')
    handles = [plt.Line2D([], [], color='0.6', lw=1, label='demonstration'),
               plt.Line2D([], [], color=_MODEL, lw=1, label='model, same conditions and T'),
               plt.Line2D([], [], color=_EXCLUDED, lw=1.4, label='excluded')]
    fig.suptitle(f"phase '{phase.name}': {len(phase.kept)} demonstrations used, "
                 f'{len(phase.demos) - len(phase.kept)} excluded')
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.legend(handles=handles, loc='lower center', ncol=3, frameon=False)
    return _save(fig, path, dpi)


def _best_coefficient(stats: PhaseStatistics, variable: str) -> CoefficientStatistics | None:
    """Return the sine coefficient of ``variable`` the conditions explain best (largest R^2)."""
    rows = [c for c in stats.coefficients
            if c.variable == variable and not c.exact and c.index >= 2
            and c.r_squared is not None and c.t_value is not None]
    return max(rows, key=lambda c: float(c.r_squared or 0.0)) if rows else None


def _figure_hyperplanes(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    phase = report.phase
    stats = report.statistics
    model = phase.model
    q = len(model.condition_names)
    conditions = model.training.conditions
    coefficients = report.coefficients
    mean = conditions.mean(axis=0)
    kept = set(phase.kept)
    excluded = [i for i in range(len(phase.demos)) if i not in kept
                and np.all(np.isfinite(phase.conditions[i]))]
    chosen = [(v, c) for v in model.variable_names
              if (c := _best_coefficient(stats, v)) is not None]
    fig = plt.figure(figsize=(5.6 * max(len(chosen), 1), 4.8))
    if not chosen or q == 0:
        ax = fig.add_subplot(1, 1, 1)
        ax.text(0.5, 0.5, 'no coefficient depends on conditions', ha='center')
        ax.axis('off')
        return _save(fig, path, dpi)
    for k, (variable, c) in enumerate(chosen):
        j = model.variable_names.index(variable)
        row = model.regression[c.index, j]            # (q + 1,)
        t_value = np.zeros(q + 1) if c.t_value is None else c.t_value
        order = np.argsort(-np.abs(t_value[:q]), kind='stable')
        axes_cond = [int(a) for a in order[:2]]
        others = [a for a in range(q) if a not in axes_cond]

        def adjusted(values: FloatArray, cond: FloatArray) -> FloatArray:
            # Partial values: what the coefficient would be with the other conditions at
            # their mean, so the points lie around the plotted slice of the hyperplane.
            return np.asarray(values - (cond[:, others] - mean[others]) @ row[others])
        points = adjusted(coefficients[:, c.index, j], conditions)
        if len(axes_cond) == 1:
            ax = fig.add_subplot(1, len(chosen), k + 1)
            a = axes_cond[0]
            grid = np.linspace(conditions[:, a].min(), conditions[:, a].max(), 20)
            line = row[-1] + row[others] @ mean[others] + row[a] * grid
            ax.plot(conditions[:, a], points, 'o', color=_KEPT, ms=3)
            ax.plot(grid, line, color=_MODEL)
            ax.set_xlabel(model.condition_names[a])
            ax.set_ylabel(c.label)
        else:
            ax = fig.add_subplot(1, len(chosen), k + 1, projection='3d')
            a, b = axes_cond
            ga, gb = np.meshgrid(
                np.linspace(conditions[:, a].min(), conditions[:, a].max(), 12),
                np.linspace(conditions[:, b].min(), conditions[:, b].max(), 12))
            plane = row[-1] + row[others] @ mean[others] + row[a] * ga + row[b] * gb
            ax.plot_surface(ga, gb, plane, color=_MODEL, alpha=0.35, linewidth=0)
            ax.scatter(conditions[:, a], conditions[:, b], points, color=_KEPT, s=8,
                       depthshade=False)
            if excluded:
                raw = np.array([phase.conditions[i] for i in excluded])
                values = np.array([_coefficient_of(phase, i, c.index, j) for i in excluded])
                ax.scatter(raw[:, a], raw[:, b], adjusted(values, raw), color=_EXCLUDED,
                           marker='x', s=25, depthshade=False)
            ax.set_xlabel(model.condition_names[a])
            ax.set_ylabel(model.condition_names[b])
            ax.set_zlabel(f'{variable} {c.label}', labelpad=6)
        ax.set_title(f'{variable} {c.label}: R^2 = {c.r_squared:.3f}', fontsize=10)
    fig.suptitle(f"phase '{phase.name}': regression hyperplanes (as Fig. 2; other "
                 'conditions at their mean)')
    fig.subplots_adjust(left=0.02, right=0.93, bottom=0.05, top=0.88, wspace=0.25)
    return _save(fig, path, dpi)


def _coefficient_of(phase: PhaseTraining, index: int, row: int, variable: int) -> float:
    """Coefficient ``row`` of ``variable`` of demonstration ``index``, kept or not."""
    from motion_model.core import encode, resample
    model = phase.model
    t, y = phase.demos[index]
    grid = resample(t, y, model.n_samples).positions
    return float(encode(grid, model.n_harmonics)[row, variable])


def _tested(stats: PhaseStatistics) -> List[Tuple[int, CoefficientStatistics]]:
    return [(k, c) for k, c in enumerate(stats.coefficients)
            if not c.exact and c.lilliefors_p_value is not None]


def _figure_qq(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    stats = report.statistics
    tested = _tested(stats)
    n_coef = stats.n_coefficients
    variables = stats.variable_names
    fig, axes = plt.subplots(1, len(variables), figsize=(4.6 * len(variables), 4.4),
                             squeeze=False)
    colours = plt.get_cmap('tab20')
    for j, variable in enumerate(variables):
        ax = axes[0][j]
        ax.plot([-3, 3], [-3, 3], color='0.5', lw=0.8)
        for k, c in tested:
            v, index = divmod(k, n_coef)
            if v != j:
                continue
            residual = report.residuals[:, index, v]
            spread = float(np.std(residual, ddof=1)) or 1.0
            standardised = np.sort((residual - residual.mean()) / spread)
            n = standardised.size
            theoretical = scipy_stats.norm.ppf((np.arange(1, n + 1) - 0.375) / (n + 0.25))
            p = float(c.lilliefors_p_value or 0.0)
            passed = p >= stats.alpha
            ax.plot(theoretical, standardised, 'o' if passed else 'x', ms=2.5 if passed else 4,
                    color=colours(index % 20), label=f'P{index} p={p:.2f}'
                    + ('' if passed else ' *'))
        ax.set_xlim(-3, 3)
        ax.set_ylim(-4.5, 4.5)
        ax.set_xlabel('normal quantile')
        ax.set_ylabel('standardised residual')
        ax.set_title(f'{variable}: coefficients P2..P{n_coef - 1}', fontsize=10)
        ax.legend(fontsize=6, ncol=2, loc='upper left', title='Lilliefors p', title_fontsize=6)
    fig.suptitle(f"phase '{stats.phase}': residual Q-Q plots (x and * : Lilliefors p < "
                 f'{stats.alpha:g})', fontsize=10)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _figure_jackknife(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    stats = report.statistics
    rows = [(c, c.jackknife_ratio) for c in stats.coefficients
            if not c.exact and c.jackknife_ratio is not None]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.32 * len(rows) + 2), 3.6))
    labels = []
    points: Dict[bool, Tuple[List[float], List[float]]] = {True: ([], []), False: ([], [])}
    for x, (c, ratios) in enumerate(rows):
        significant = (np.zeros(len(c.terms), dtype=bool) if c.p_value is None
                       else c.p_value < stats.alpha)
        for ratio, flag in zip(np.maximum(ratios, 1e-6), significant):
            points[bool(flag)][0].append(x)
            points[bool(flag)][1].append(float(ratio))
        labels.append(f'{c.variable} P{c.index}')
    ax.scatter(*points[True], color=_KEPT, s=14, zorder=3,
               label=f'significant (p < {stats.alpha:g})')
    ax.scatter(*points[False], facecolors='none', edgecolors='0.5', s=14, zorder=2,
               label='not significant')
    ax.set_yscale('log')
    ax.axhline(JACKKNIFE_CLAIM_RATIO, color=_MODEL, lw=1, label='0.1 (one order)')
    ax.axhline(0.01, color=_MODEL, lw=1, ls='--', label='0.01 (two orders)')
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels(labels, rotation=90, fontsize=7)
    ax.set_ylabel('jackknife std / |estimate|')
    ax.legend(fontsize=7, loc='upper left', ncol=2)
    ax.set_title(f"phase '{stats.phase}': jackknife ratios of the entries of F", fontsize=10)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _figure_loo(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    stats = report.statistics
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    width = 0.4
    for offset, result, label, color in (
            (-width / 2, stats.coefficient_loo, 'coefficients', _KEPT),
            (width / 2, stats.trajectory_loo, 'trajectories', _MODEL)):
        if result is None:
            continue
        x = np.arange(result.errors.size) + offset
        ax.bar(x, result.errors * 1e3, width=width, color=color,
               label=f'{label}: mean {result.mean * 1e3:.2f} mm')
    ax.set_xlabel('demonstration (kept, in order)')
    ax.set_ylabel('mean distance [mm]')
    ax.legend(fontsize=8)
    ax.set_title(f"phase '{stats.phase}': leave-one-out error", fontsize=10)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _figure_band(report: PhaseReport, path: pathlib.Path, dpi: int) -> pathlib.Path:
    band = report.band
    names = report.phase.model.variable_names
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.0), squeeze=False)
    if band is not None:
        # Deviations from the prediction, so that every left-out demonstration fits one panel.
        for j, ax in enumerate(axes[0]):
            for i in range(band.observed.shape[0]):
                ax.fill_between(band.tau, -band.half_width[i, :, j] * 1e3,
                                band.half_width[i, :, j] * 1e3, color=_MODEL, alpha=0.06,
                                linewidth=0)
                ax.plot(band.tau, (band.observed[i, :, j] - band.mean[i, :, j]) * 1e3,
                        color=_KEPT, linewidth=0.6)
            ax.set_xlabel('tau')
            ax.set_title(names[j], fontsize=9)
        axes[0][0].set_ylabel('left-out demo minus prediction [mm]')
        fig.suptitle(f"phase '{report.statistics.phase}': {band.level:.0%} predictive band "
                     f'(shaded), coverage {100 * band.coverage:.1f}% of '
                     f'{band.counted} samples', fontsize=10)
    fig.tight_layout()
    return _save(fig, path, dpi)


# -- HTML ------------------------------------------------------------------------------------
def _band_text(band: BandCoverage | None) -> str:
    if band is None:
        return 'Too few demonstrations for a band with residual degrees of freedom.'
    return (f'Each demonstration left out in turn, the model refitted on the others predicts it '
            f'with the {band.level:.0%} band of its predictive distribution (Student t on the '
            f'residual degrees of freedom): {band.inside} of {band.counted} samples '
            f'({100 * band.coverage:.1f}%) lie inside (target 90-99%; exact start and end '
            'points not counted).')


def _fmt(value: float | None, spec: str = '.4g') -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if math.isinf(value):
        return 'inf'
    return format(value, spec)


def _img(path: pathlib.Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode('ascii')
    return (f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'
            f'<figcaption>{html.escape(path.name)}</figcaption></figure>')


def _verdict(value: bool | None) -> str:
    if value is None:
        return '<span class="na">not testable</span>'
    return '<span class="ok">holds</span>' if value else '<span class="no">does not hold</span>'


def _claim_lines(reports: Dict[str, PhaseReport]) -> List[str]:
    lines = []
    for name, report in reports.items():
        claims = report.statistics.claims
        gaussian = ('not testable' if claims.gaussian_holds is None else
                    f'{claims.n_gaussian}/{claims.n_tested} coefficients pass Lilliefors '
                    f'(binomial p = {_fmt(claims.binomial_p_value, ".2g")}): '
                    + ('holds' if claims.gaussian_holds else 'does NOT hold'))
        jackknife = ('not computable' if claims.jackknife_holds is None else
                     f'median ratio {_fmt(claims.median_jackknife_ratio, ".3g")} over all '
                     f'{claims.n_ratios} entries of F: '
                     + ('holds' if claims.jackknife_holds else 'does NOT hold'))
        relevant = ('no significant entry' if report.significant_holds is None else
                    f'{_fmt(report.significant_median_ratio, ".3g")} over the '
                    f'{report.n_significant} significant entries: '
                    + ('holds' if report.significant_holds else 'does NOT hold'))
        lines.append(f'{name}: residuals Gaussian-like: {gaussian}; jackknife << estimate: '
                     f'{jackknife}; {relevant}')
    return lines


def _overall(reports: Dict[str, PhaseReport]) -> str:
    count = len(reports)
    gaussian = sum(1 for r in reports.values() if r.statistics.claims.gaussian_holds)
    every = sum(1 for r in reports.values() if r.statistics.claims.jackknife_holds)
    relevant = sum(1 for r in reports.values() if r.significant_holds)
    return (f'On this data the residuals are Gaussian-like in {gaussian} of {count} phases; the '
            f'jackknife deviation is at least an order of magnitude below the estimate for the '
            f'significant ("relevant") entries of F in {relevant} of {count} phases, and over '
            f'every entry in {every} of {count}.')


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]], cls: str = '') -> str:
    head = ''.join(f'<th>{h}</th>' for h in headers)
    body = ''.join('<tr>' + ''.join(f'<td>{cell}</td>' for cell in row) + '</tr>'
                   for row in rows)
    attribute = f' class="{cls}"' if cls else ''
    return f'<table{attribute}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _coefficient_tables(report: PhaseReport) -> str:
    stats = report.statistics
    q = len(stats.condition_names)
    rows = []
    for c in stats.coefficients:
        ratio = None if c.jackknife_ratio is None else float(np.median(c.jackknife_ratio))
        rows.append([html.escape(c.variable), html.escape(c.label), _fmt(c.r_squared, '.4f'),
                     _fmt(c.f_value, '.4g'), _fmt(c.f_p_value, '.2g'),
                     _fmt(c.lilliefors_p_value, '.3g'), _fmt(ratio, '.3g'),
                     html.escape(c.note)])
    summary = _table(['variable', 'coefficient', 'R^2', f'F({q}, {stats.residual_dof})',
                      'p(F)', 'Lilliefors p', 'median jk ratio', 'note'], rows)
    level = f'{1 - stats.alpha:.0%}'
    details = []
    for c in stats.coefficients:
        detail_rows = []
        for k, term in enumerate(c.terms):
            def cell(values: FloatArray | None, spec: str, k: int = k) -> str:
                return '-' if values is None else _fmt(float(values[k]), spec)
            interval = ('-' if c.ci_low is None or c.ci_high is None
                        else f'[{c.ci_low[k]:.4g}, {c.ci_high[k]:.4g}]')
            detail_rows.append([html.escape(term), _fmt(float(c.estimate[k]), '.4g'),
                                cell(c.std_error, '.3g'), interval, cell(c.t_value, '.3g'),
                                cell(c.p_value, '.2g'), cell(c.jackknife_std, '.3g'),
                                cell(c.jackknife_ratio, '.3g')])
        details.append(f'<h4>{html.escape(c.variable)} {html.escape(c.label)}</h4>' + _table(
            ['term', 'estimate', 'std err', f'{level} CI', 't', 'p', 'jk std', 'jk ratio'],
            detail_rows, 'detail'))
    return (summary + f'<details><summary>every entry of F with its {level} interval, t-test '
            'and jackknife</summary>' + ''.join(details) + '</details>')


def _excluded_table(phase: PhaseTraining) -> str:
    if not phase.exclusions:
        return '<p>No demonstration was excluded.</p>'
    rows = []
    for e in phase.exclusions:
        where = phase.sources[e.index]
        rows.append([str(e.index), html.escape(where.source), str(where.segment),
                     f'{where.start_s:.3f}', f'{where.end_s - where.start_s:.3f}',
                     html.escape(e.kind), _fmt(e.score, '.2f'), html.escape(e.message)])
    return _table(['#', 'recording', 'segment', 'start [s]', 'T [s]', 'kind', 'score', 'why'],
                  rows)


def _harmonics_text(phase: PhaseTraining, constraint: Dict[str, Any] | None) -> str:
    model = phase.model
    spec = phase.spec
    how = ('given in the task file' if not isinstance(spec.n_harmonics, str) else
           f'chosen for an RMS reconstruction error of at most '
           f'{spec.reconstruction_tolerance_m * 1e3:g} mm')
    durations = model.training.durations
    velocity = ', '.join(f'{v}: {phase.final_velocity[v]:+.3f} &plusmn; '
                         f'{phase.final_velocity_std[v]:.3f} m/s' for v in phase.final_velocity)
    return (f'<p>N = <b>{model.n_harmonics}</b> harmonics ({how}); tau grid of '
            f'{model.n_samples} points; durations {durations.min():.3f}-{durations.max():.3f} s '
            f'(mean {durations.mean():.3f} s); duration rule <code>{spec.duration}</code>; '
            f'final velocity at tau = 1 over the kept demonstrations: {velocity}.</p>'
            + ('' if not constraint else
               '<p>Final-velocity constraint imposed when the phase is generated (eq. 9): '
               + ', '.join(f'{html.escape(v)} = {value:+.3f} m/s' + (
                   ' (from the demonstrations: the trajectory for the mean training '
                   'conditions)' if spec.final_velocity.get(v) == FROM_DEMONSTRATIONS else '')
                   for v, value in constraint['final_velocity'].items())
               + '; free conditions '
               + html.escape(', '.join(constraint['free_conditions'])) + '.</p>'))


_STYLE = """
body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:0.5em 0;font-size:0.85em}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
td:last-child,th:last-child{text-align:left}
table.detail{font-size:0.8em}
img{max-width:100%}
figure{margin:0.5em 0}
figcaption{font-size:0.75em;color:#777}
.ok{color:#2a7d2a;font-weight:bold}.no{color:#b22;font-weight:bold}.na{color:#777}
h2{border-bottom:2px solid #1f77b4;padding-bottom:2px}
"""


def _slug(text: str) -> str:
    return re.sub(r'[^A-Za-z0-9_-]+', '-', text).strip('-') or 'phase'


def write_report(result: TrainingResult, directory: PathLike, *, alpha: float = 0.05,
                 dpi: int = 90, title: str | None = None) -> ReportFiles:
    """Write the training report: ``report.html`` and the PNG files into ``directory``.

    Parameters
    ----------
    result : TrainingResult
        From :func:`motion_model.training.train`.
    directory : str or path-like
        Created if missing; existing files of the same names are replaced.
    alpha : float
        Significance level of the tests and intervals.
    dpi : int
        Resolution of the pictures.
    title : str, optional
        Page title (default from the task name).

    Returns
    -------
    ReportFiles
    """
    out = pathlib.Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    reports = {name: analyse_phase(phase, alpha) for name, phase in result.phases.items()}
    images: List[pathlib.Path] = []
    sections: List[str] = []
    summary_rows = []
    constraints = result.task_model.extra.get('constraints', {})
    for name, report in reports.items():
        phase = report.phase
        stats = report.statistics
        slug = _slug(name)
        figures = {}
        for key, draw in (('demonstrations', _figure_demonstrations),
                          ('hyperplanes', _figure_hyperplanes), ('qq', _figure_qq),
                          ('jackknife', _figure_jackknife), ('loo', _figure_loo),
                          ('band', _figure_band)):
            figures[key] = draw(report, out / f'{slug}_{key}.png', dpi)
            images.append(figures[key])
        claims = stats.claims
        loo = stats.trajectory_loo
        summary_rows.append([
            f'<a href="#{slug}">{html.escape(name)}</a>', str(sum(phase.reasons.values())),
            str(len(phase.demos)), str(len(phase.kept)), str(len(phase.exclusions)),
            str(phase.model.n_harmonics),
            f'{claims.n_gaussian}/{claims.n_tested} {_verdict(claims.gaussian_holds)}',
            f'{_fmt(report.significant_median_ratio, ".3g")} '
            f'{_verdict(report.significant_holds)}',
            f'{_fmt(claims.median_jackknife_ratio, ".3g")} {_verdict(claims.jackknife_holds)}',
            '-' if loo is None else f'{loo.mean * 1e3:.2f}',
            '-' if report.band is None else f'{100 * report.band.coverage:.1f}'])
        reasons = ', '.join(f'{html.escape(r)} &times;{n}' for r, n in phase.reasons.items())
        notes = ''.join(f'<li>{html.escape(n)}</li>' for n in stats.notes + (
            phase.fit.screening.notes if phase.fit is not None else ()))
        loo_text = []
        for label, value in (('coefficients', stats.coefficient_loo), ('trajectories', loo)):
            if value is not None:
                loo_text.append(f'<li>{label} ({html.escape(value.method)}): mean '
                                f'{value.mean * 1e3:.2f} mm, median {value.median * 1e3:.2f} mm, '
                                f'max {value.maximum * 1e3:.2f} mm</li>')
        sections.append(
            f'<section id="{slug}"><h2>Phase {html.escape(name)}</h2>'
            f'<div id="{slug}-summary"><p>{sum(phase.reasons.values())} segments ({reasons}); '
            f'{len(phase.demos)} demonstrations, {len(phase.kept)} used, '
            f'{len(phase.exclusions)} excluded. Variables '
            f'{html.escape(", ".join(phase.model.variable_names))}; conditions '
            f'{html.escape(", ".join(phase.model.condition_names))}.</p>'
            + (f'<ul>{notes}</ul>' if notes else '') + '</div>'
            f'<div id="{slug}-demonstrations"><h3>Demonstrations and regenerated curves</h3>'
            f'{_img(figures["demonstrations"], "demonstrations")}</div>'
            f'<div id="{slug}-hyperplanes"><h3>Regression hyperplanes</h3>'
            f'{_img(figures["hyperplanes"], "hyperplanes")}</div>'
            f'<div id="{slug}-qq"><h3>Residual Q-Q plots (Lilliefors)</h3>'
            f'{_img(figures["qq"], "Q-Q plots")}</div>'
            f'<div id="{slug}-coefficients"><h3>Coefficients: OLS, F-tests, '
            f'{1 - alpha:.0%} intervals</h3>{_coefficient_tables(report)}</div>'
            f'<div id="{slug}-jackknife"><h3>Jackknife ratios</h3>'
            f'{_img(figures["jackknife"], "jackknife ratios")}'
            f'<p>{html.escape(_claim_lines({name: report})[0])}</p></div>'
            f'<div id="{slug}-loo"><h3>Leave-one-out errors</h3>'
            f'{_img(figures["loo"], "leave-one-out errors")}<ul>{"".join(loo_text)}</ul></div>'
            f'<div id="{slug}-band"><h3>Predictive band on left-out demonstrations</h3>'
            f'{_img(figures["band"], "predictive band")}<p>{_band_text(report.band)}</p></div>'
            f'<div id="{slug}-harmonics"><h3>Harmonics and durations</h3>'
            f'{_harmonics_text(phase, constraints.get(name))}</div>'
            f'<div id="{slug}-excluded"><h3>Excluded demonstrations</h3>'
            f'{_excluded_table(phase)}</div></section>')
    summary_lines = tuple([_overall(reports)] + _claim_lines(reports))
    timings = result.timings
    page_title = title or f'Training report: task {result.spec.name}'
    header = (
        f'<h1>{html.escape(page_title)}</h1><p>Task file <code>'
        f'{html.escape(result.spec.source)}</code>; recordings: '
        f'{html.escape(", ".join(result.sources))} ({result.n_samples} pose samples). Training '
        f'took {timings.get("total", 0.0):.2f} s (read {timings.get("read", 0.0):.2f} s, segment '
        f'{timings.get("segment", 0.0):.2f} s, fit {timings.get("fit", 0.0):.2f} s).</p>')
    summary = (
        '<section id="summary"><h2>Summary: the paper\'s claims on this data</h2>'
        f'<p>{html.escape(summary_lines[0])}</p>'
        + _table(['phase', 'segments', 'demonstrations', 'used', 'excluded', 'N',
                  'Lilliefors pass', 'jk ratio (significant)', 'jk ratio (all)',
                  'LOO [mm]', '95% band coverage [%]'], summary_rows)
        + '<ul>' + ''.join(f'<li>{html.escape(line)}</li>' for line in summary_lines[1:])
        + '</ul><p>The claims (section III-C): a Lilliefors test on the regression residuals '
        'confirms "Gaussian-like" (holds when no more coefficients fail than the significance '
        'level predicts by chance); the jackknife deviation of the estimated planes is "one or '
        f'two orders of magnitude" below the estimates (holds when the median ratio is at most '
        f'{JACKKNIFE_CLAIM_RATIO:g}).</p></section>')
    learned, pictures = learned_section(result, out, dpi, _img)
    images.extend(pictures)
    document = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>'
                f'{html.escape(page_title)}</title><style>{_STYLE}</style></head><body>'
                f'{header}{summary}{learned}{"".join(sections)}</body></html>')
    page = out / 'report.html'
    page.write_text(document, encoding='utf-8')
    return ReportFiles(html=page, images=tuple(images), summary=summary_lines, phases=reports)
