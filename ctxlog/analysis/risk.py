"""Failure risk: which violations lead to a failure, learned from fault-injection outcomes.

A context-specific envelope says that a sample is *unusual* for its subtask, not that it is
*dangerous*: a grasper loosened to 0.3 rad while carrying is far outside every demonstration
(they hold the block at 0.11 rad) yet the block stays in the jaws; a 2 cm jump of the tool high
above the table does no harm. Counting every violation as a predicted failure (the study's rule)
therefore turns real, harmless deviations into false alarms.

:class:`FailureRisk` grades violations by *how far* beyond the bound they went. Its features,
for one log at time ``t``, are per ``arm parameter bound`` (e.g. ``left grasper upper``) the
largest excess beyond the bound (in the parameter's unit, m or rad) reached by any violation up
to ``t`` (0 if none): what a live monitor knows at ``t`` (:attr:`Violation.steps`). The model is
a shallow decision tree (scikit-learn) with **monotone** constraints, so a larger excess never
lowers the risk; fitted on runs labelled failure / no failure (a fault-injection campaign, the
simulator's truth), with failure runs described only by what happened *strictly before* their
failure. The tree's failure leaves are kept as rules, "``left grasper upper >= 0.36 rad``"
(conjunctions), which are the whole learned state: arrays of conditions (key index, threshold,
rule index) evaluated causally over all rules in one numpy expression, readable
(:meth:`FailureRisk.rules`) and JSON-serializable. An alarm is raised at the first time a rule
holds, and stands (features only grow).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator

from ..errors import ModelError
from ..log import Key, with_decoding, write_text_atomic
from .estimator import check_fitted
from .jsonfile import read_json
from .violations import Violation

# 1: the decoding read is the parameter "path"; 2: "decoding"
RISK_FORMAT = 2
RISK_FORMATS = (1, 2)  # what FailureRisk.from_dict reads


@dataclass
class RiskAlarm:
    """When the risk model first predicted a failure, and which rule fired (times ns)."""

    t_ns: int
    failure: str  # the failure type the rule predicts
    rule: str
    violations: list[Violation]  # the violations whose excess made the rule hold

    def metadata(self) -> dict[str, str]:
        """Event key/values (all strings), as written to ``/ctxlog/risk_alarms``."""
        return {"failure": self.failure, "rule": self.rule, "keys": ",".join(sorted({v.key for v in self.violations})),
                "subtask_name": self.violations[-1].subtask_name if self.violations else "",
                Key.DECODING: self.violations[-1].decoding if self.violations else "",
                "first_violation_ns": str(min(v.start_ns for v in self.violations)) if self.violations else ""}

    def message(self) -> str:
        where = f" during '{self.violations[-1].subtask_name}'" if self.violations else ""
        return f"predicted failure: {self.failure}{where} ({self.rule})"

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, **self.metadata()}


def margin_key(margin: float | str | dict[str, Any] | None) -> str:
    """The campaign's name of an annotate margin: a number of sd as ``"0"``, ``"1"``, ...; the
    model's calibrated margins (None, "auto", "calibrated" or a per-parameter map) as
    ``"calibrated"``."""
    if margin is None or isinstance(margin, dict) or margin in ("auto", "calibrated"):
        return "calibrated"
    return f"{float(margin):g}"


def risk_key(v: Violation, per_subtask: bool) -> str:
    """Feature name of a violation: ``arm parameter bound``, with ``in <subtask>`` if ``per_subtask``."""
    return f"{v.key} in {v.subtask_name}" if per_subtask else v.key


def _violation_steps(v: Violation) -> list[tuple[int, float]]:
    """A violation's excess steps; one at its start with its extreme for one recorded without."""
    return v.steps or [(v.start_ns, abs(v.extreme - v.limit))]


def _steps(violations: Sequence[Violation], keys: Sequence[str], decoding: str | None, per_subtask: bool = False
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Violation]]:
    """All steps of ``violations`` (of ``decoding``; None: both) on ``keys``: times, key index,
    excess, source."""
    col = {k: i for i, k in enumerate(keys)}
    ts: list[int] = []
    ks: list[int] = []
    xs: list[float] = []
    src: list[Violation] = []
    for v in violations:
        key = risk_key(v, per_subtask)
        if (decoding is not None and v.decoding != decoding) or key not in col:
            continue
        steps = _violation_steps(v)
        ts += [s[0] for s in steps]
        xs += [s[1] for s in steps]
        ks += [col[key]] * len(steps)
        src += [v] * len(steps)
    t = np.asarray(ts, np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], np.asarray(ks, np.int64)[order], np.asarray(xs, float)[order], [src[i] for i in order]


def record_setting(violations: Sequence[Violation]) -> list[Violation]:
    """The violations with a step that raises the running maximum excess of their key
    (``arm parameter bound in subtask``) to a new high (ties at the earliest), in their order:
    :func:`excess_features` at any time and :meth:`FailureRisk.alarm`'s time and rule are the
    same on them as on all (per subtask or not: a new high of a key is one of its subtask's too).
    A log that sits out of bounds for minutes has thousands of violations and a few of these."""
    best: dict[tuple[str, str], float] = {}
    keep: set[int] = set()
    steps = sorted(((int(t), float(x), i) for i, v in enumerate(violations)
                    for t, x in _violation_steps(v)), key=lambda s: s[0])
    for _, x, i in steps:
        v = violations[i]
        key = (v.decoding, risk_key(v, True))
        if x > best.get(key, -np.inf):
            best[key] = x
            keep.add(i)
    return [v for i, v in enumerate(violations) if i in keep]


def excess_features(violations: Sequence[Violation], keys: Sequence[str], *, until_ns: int | None = None,
                    decoding: str | None = "causal", per_subtask: bool = False) -> np.ndarray:
    """Largest excess beyond the bound per key over the steps before ``until_ns`` (exclusive;
    None = all) of the violations of ``decoding`` (None: both), 0 where a key was not violated.
    float[len(keys)], in each key's unit."""
    t, k, x, _ = _steps(violations, keys, decoding, per_subtask)
    out = np.zeros(len(keys))
    sel = t < until_ns if until_ns is not None else np.ones(len(t), bool)
    np.maximum.at(out, k[sel], x[sel])
    return out


class FailureRisk(BaseEstimator):
    """Which violations predict a failure (a monotone decision tree, kept as rules).

    Args:
        max_depth: depth of the tree (2: rules of at most two conditions).
        min_samples_leaf: smallest number of runs behind a leaf.
        decoding: which violations to read, by the decoding of the context they were found on
            ("causal": the live monitor's, "offline", or None: both).
        unit_margin: a learned threshold is placed this fraction of the way from the largest
            harmless excess to the smallest failing one (0.5 = midway, as the tree does).
        per_subtask: features per ``arm parameter bound in <subtask>`` instead of per
            ``arm parameter bound`` (more features: needs larger campaigns).
        failure_weight: a missed failure weighs this many times a false alarm (after balancing).
        others_negative: each failure type's tree counts the other types' runs as negatives.

    The excess is measured against a context model's envelopes at one margin, so a risk model
    is only valid with them: ``context_`` records the margin and the sha256 of the context
    model(s) (:meth:`ContextModel.sha256`) its runs were annotated with, and :meth:`check_context`
    refuses others.

    Learned state (arrays; K features, R rules, C conditions over all rules):

    - ``keys_`` str[K]: feature names (``arm parameter bound``, ``... in <subtask>`` if
      ``per_subtask``), the columns of :func:`excess_features`;
    - ``failure_`` str[R]: the failure type each rule predicts;
    - ``rule_index_``, ``key_index_`` int64[C] and ``excess_ge_`` float[C] (the key's unit, m
      or rad): condition c reads "feature ``keys_[key_index_[c]]`` excess >= ``excess_ge_[c]``"
      and belongs to rule ``rule_index_[c]`` (non-decreasing: a rule's conditions are
      consecutive, in the order they were learned); a rule holds when all its conditions do;
    - ``n_runs_``, ``n_failures_``: the runs and failures seen in :meth:`fit`;
    - ``units_`` (key -> unit) and ``context_`` stay mappings: both are metadata, written back
      to the file as read (``units_`` holds every key seen in training, in the order first
      seen, not only the features) and never used to evaluate a rule.

    :meth:`rules` gives the readable view, ``[(failure type, [(key, threshold), ...]), ...]``,
    and :meth:`set_rules` sets the arrays from it. JSON only at the file boundary
    (:meth:`to_dict` / :meth:`from_dict`). Before :meth:`fit` (or :meth:`from_dict`) every
    method that needs the learned state raises ``NotFittedError``.
    """

    _state: ClassVar[tuple[str, ...]] = ("keys_", "units_", "context_", "n_runs_", "n_failures_", "failure_",
                                         "rule_index_", "key_index_", "excess_ge_")

    def __init__(self, max_depth: int = 2, min_samples_leaf: int = 2, decoding: str | None = "causal",
                 unit_margin: float = 0.5, per_subtask: bool = False, failure_weight: float = 1.0,
                 others_negative: bool = True) -> None:
        self.others_negative = others_negative
        self.per_subtask = per_subtask
        self.failure_weight = failure_weight
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.decoding = decoding
        self.unit_margin = unit_margin

    # -- learning ------------------------------------------------------------------------
    def fit(self, runs: Sequence[Sequence[Violation]], failure_ns: Sequence[int | None],
            failure_type: Sequence[str] | None = None, keys: Sequence[str] | None = None,
            units: dict[str, str] | None = None, context: dict[str, Any] | None = None) -> FailureRisk:
        """Fit on runs (each the violations of one log) and their first failure time (None: the
        run ended without failure). Failure runs are described by their violations strictly
        before the failure, so a rule never learns from what the failure itself caused.

        ``failure_type`` (one per run, "" for none): one tree per type, fitted on that type's
        failures against every other run (``others_negative``; else against the runs without
        failure only), so that each rule says which failure it predicts (a grasper that opens
        predicts a drop, a tool that dives a collision) and does not fire on another's pattern."""
        from sklearn.tree import DecisionTreeClassifier

        if len(runs) != len(failure_ns):
            raise ModelError(f"{len(runs)} runs but {len(failure_ns)} outcomes")
        types = [("failure" if f is not None else "") for f in failure_ns] if failure_type is None else \
            [(str(t) or "failure") if f is not None else "" for f, t in zip(failure_ns, failure_type, strict=True)]
        if keys is None:
            keys = sorted({risk_key(v, self.per_subtask) for r in runs for v in r
                           if self.decoding is None or v.decoding == self.decoding})
        self.keys_ = np.array([str(k) for k in keys], dtype=object)
        self.units_ = dict(units or {})
        for r in runs:
            for v in r:
                self.units_.setdefault(risk_key(v, self.per_subtask), v.unit)
        self.context_ = dict(context or {})
        y_any = np.array([f is not None for f in failure_ns], bool)
        self.n_runs_, self.n_failures_ = len(y_any), int(y_any.sum())
        rules: list[tuple[str, list[tuple[str, float]]]] = []
        self.set_rules(rules)
        if not len(self.keys_) or not y_any.any():
            return self
        keys_list = self.keys_.tolist()
        X = np.stack([excess_features(r, keys_list, until_ns=f, decoding=self.decoding, per_subtask=self.per_subtask)
                      for r, f in zip(runs, failure_ns, strict=True)])
        for ft in sorted({t for t in types if t}):
            sel = np.ones(len(types), bool) if self.others_negative else np.array([t in ("", ft) for t in types], bool)
            y = np.array([t == ft for t in types], bool)[sel]
            if y.all():  # no harmless run to learn from: any violation predicts this failure
                rules += [(ft, [(k, 0.0)]) for k in keys_list]
                continue
            # balanced classes, then a missed failure weighs failure_weight times a false alarm
            w_pos = self.failure_weight * (len(y) - y.sum()) / y.sum()
            tree = DecisionTreeClassifier(max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf,
                                          class_weight={False: 1.0, True: float(w_pos)}, monotonic_cst=[1] * len(self.keys_),
                                          random_state=0).fit(X[sel], y)
            rules += [(ft, r) for r in self._rules(tree, X[sel])]
        self.set_rules(rules)
        return self

    def _rules(self, tree: Any, X: np.ndarray) -> list[list[tuple[str, float]]]:
        """Failure leaves of ``tree`` as conjunctions of lower thresholds. Under the monotone
        constraint a failure leaf's upper (<=) conditions can be dropped without changing the
        union of failure regions. Thresholds are re-placed between the training values on
        either side (``unit_margin``)."""
        t = tree.tree_
        cls = [bool(c) for c in tree.classes_]
        pos = cls.index(True)
        rules: list[list[tuple[int, float]]] = []

        def walk(node: int, conds: list[tuple[int, float]]) -> None:
            if t.children_left[node] == -1:
                if int(np.argmax(t.value[node][0])) == pos:
                    rules.append(list(conds))
                return
            f, thr = int(t.feature[node]), float(t.threshold[node])
            walk(int(t.children_left[node]), conds)
            walk(int(t.children_right[node]), [*conds, (f, thr)])

        walk(0, [])
        out: list[list[tuple[str, float]]] = []
        for conds in rules:
            rule: list[tuple[str, float]] = []
            for f, thr in conds:
                below, above = X[X[:, f] <= thr, f], X[X[:, f] > thr, f]
                lo = float(below.max()) if below.size else 0.0
                hi = float(above.min()) if above.size else thr
                rule.append((str(self.keys_[f]), lo + self.unit_margin * (hi - lo)))
            if rule and rule not in out:  # a failure root (no split): nothing separates
                out.append(rule)
        # a rule implied by another (same keys, higher thresholds) adds nothing
        uniq = []
        for r in out:
            if not any(o is not r and set(dict(o)) <= set(dict(r)) and all(dict(r)[k] >= v for k, v in o)
                       for o in out):
                uniq.append(r)
        return uniq

    # -- prediction ----------------------------------------------------------------------
    def check_context(self, model_sha256: str | Sequence[str], margin: str, where: str = "risk model") -> None:
        """Raise ModelError unless this risk model was fitted on violations of the context model
        ``model_sha256`` (its hash, or every hash it is known by: :attr:`ContextModel.identities`)
        at ``margin`` (nothing is checked for what ``context_`` does not record)."""
        self._check()
        shas = self.context_.get("model_sha256") or []
        mine = [model_sha256] if isinstance(model_sha256, str) else list(model_sha256)
        if shas and not set(mine) & set(shas):
            raise ModelError(f"{where}: fitted on violations of context model(s) {', '.join(s[:12] for s in shas)}, "
                             f"not {mine[0][:12]}: its thresholds are excesses beyond those models' "
                             "bounds (annotate with the campaign's model)")
        m = self.context_.get("margin")
        if m is not None and str(m) != str(margin):
            raise ModelError(f"{where}: fitted at margin {m!r}, not {margin!r}: annotate with --margin {m}")

    def _check(self) -> None:
        check_fitted(self, self._state)

    def predict(self, runs: Sequence[Sequence[Violation]]) -> np.ndarray:
        """bool[len(runs)]: will the run fail (did any rule hold at some time)."""
        return np.array([self.alarm(r) is not None for r in runs], bool)

    def rule_holds(self, features: np.ndarray) -> np.ndarray:
        """bool[..., R]: which rules hold on ``features`` (float[..., K], an excess per key of
        :attr:`keys_`, in its unit, as :func:`excess_features` gives it): a rule holds when every
        one of its conditions ``excess >= excess_ge_`` does (one numpy expression over all rules)."""
        self._check()
        f = np.asarray(features, float)
        if f.shape[-1] != len(self.keys_):
            raise ValueError(f"features have {f.shape[-1]} columns, the risk model {len(self.keys_)} keys")
        n_rules, n_conds = len(self.failure_), len(self.rule_index_)
        ok = f[..., self.key_index_] >= self.excess_ge_  # bool[..., C]
        member = np.zeros((n_conds, n_rules))  # condition c belongs to rule rule_index_[c]
        member[np.arange(n_conds), self.rule_index_] = 1.0
        return ok.astype(float) @ member >= np.bincount(self.rule_index_, minlength=n_rules)

    def alarm(self, violations: Sequence[Violation]) -> RiskAlarm | None:
        """The first time a rule holds on the causal features of ``violations``, or None (ties
        between rules at one time go to the rule listed first)."""
        self._check()
        if not len(self.failure_):
            return None
        keys = self.keys_.tolist()
        t, k, x, src = _steps(violations, keys, self.decoding, self.per_subtask)
        if len(t) == 0:
            return None
        # features at each step: running maximum per key (the monitor's knowledge at that time)
        m = np.zeros((len(t), len(keys)))
        m[np.arange(len(t)), k] = x
        m = np.maximum.accumulate(m, axis=0)
        holds = self.rule_holds(m)  # bool[steps, R]
        fired = np.flatnonzero(holds.any(axis=0))
        if not len(fired):
            return None
        first = np.argmax(holds[:, fired], axis=0)  # the first step at which each fired rule holds
        j = int(np.argmin(t[first]))  # the earliest; argmin keeps the first rule of a tie
        ri, i = int(fired[j]), int(first[j])
        rule = self._rule(ri)
        rule_keys = {key for key, _ in rule}
        seen: dict[int, Violation] = {}
        for v in src[: i + 1]:
            if risk_key(v, self.per_subtask) in rule_keys:
                seen.setdefault(id(v), v)
        why = list(seen.values())
        return RiskAlarm(int(t[i]), str(self.failure_[ri]), self.describe(rule), why)

    def _rule(self, ri: int) -> list[tuple[str, float]]:
        """Rule ``ri``'s conditions, readable: ``[(key, threshold), ...]``."""
        sel = self.rule_index_ == ri
        return [(str(self.keys_[j]), thr) for j, thr in zip(self.key_index_[sel].tolist(),
                                                            self.excess_ge_[sel].tolist(), strict=True)]

    def rules(self) -> list[tuple[str, list[tuple[str, float]]]]:
        """The learned rules, readable: ``[(failure type, [(key, threshold), ...]), ...]``, a
        threshold meaning excess >= threshold (the key's unit), all of which must hold."""
        self._check()
        conds: list[list[tuple[str, float]]] = [[] for _ in range(len(self.failure_))]
        for r, j, thr in zip(self.rule_index_.tolist(), self.key_index_.tolist(), self.excess_ge_.tolist(),
                             strict=True):
            conds[r].append((str(self.keys_[j]), thr))
        return [(str(ft), c) for ft, c in zip(self.failure_.tolist(), conds, strict=True)]

    def set_rules(self, rules: Sequence[tuple[str, Sequence[tuple[str, float]]]]) -> FailureRisk:
        """Set the rule arrays (``failure_``, ``rule_index_``, ``key_index_``, ``excess_ge_``)
        from the readable form :meth:`rules` gives; every key must be one of :attr:`keys_`.
        Returns self."""
        col = {str(k): i for i, k in enumerate(self.keys_.tolist())}
        unknown = {str(k) for _, conds in rules for k, _ in conds} - set(col)
        if unknown:
            raise ModelError(f"rules name unknown keys {sorted(unknown)}")
        self.failure_ = np.array([str(ft) for ft, _ in rules], dtype=object)
        self.rule_index_ = np.array([r for r, (_, conds) in enumerate(rules) for _ in conds], np.int64)
        self.key_index_ = np.array([col[str(k)] for _, conds in rules for k, _ in conds], np.int64)
        self.excess_ge_ = np.array([float(thr) for _, conds in rules for _, thr in conds], float)
        return self

    def describe(self, rule: Sequence[tuple[str, float]]) -> str:
        """A readable rule's text, ``"left grasper upper excess >= 0.3591 rad"`` (thresholds to 4
        significant digits, in the key's unit)."""
        return " and ".join(f"{k} excess >= {thr:.4g} {self.units_.get(k, '')}".rstrip() for k, thr in rule)

    # -- serialization -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The risk file's JSON object (format 2): the rule arrays as readable rules."""
        self._check()
        rules = self.rules()
        return {"format": RISK_FORMAT, "kind": "ctxlog.FailureRisk",
                "params": {"max_depth": self.max_depth, "min_samples_leaf": self.min_samples_leaf,
                           Key.DECODING: self.decoding, "unit_margin": self.unit_margin, "per_subtask": self.per_subtask,
                           "failure_weight": self.failure_weight, "others_negative": self.others_negative},
                "context": self.context_, "keys": self.keys_.tolist(), "units": self.units_, "n_runs": self.n_runs_,
                "n_failures": self.n_failures_,
                "rules": [{"failure": ft, "all": [{"key": k, "excess_ge": thr} for k, thr in r]}
                          for ft, r in rules],
                "rules_text": [f"{ft}: {self.describe(r)}" for ft, r in rules]}

    @classmethod
    def from_dict(cls, doc: dict[str, Any], where: str = "risk model") -> FailureRisk:
        """A risk model from its JSON object; every format ctxlog has written loads (format 1:
        the decoding read is the parameter ``path``)."""
        if doc.get("kind") != "ctxlog.FailureRisk" or doc.get("format") not in RISK_FORMATS:
            raise ModelError(f"{where}: not a ctxlog failure-risk model (kind {doc.get('kind')!r}, "
                             f"format {doc.get('format')!r}; expected ctxlog.FailureRisk format "
                             f"{', '.join(map(str, RISK_FORMATS))})")
        try:
            params = with_decoding(doc["params"])  # format 1: "path"
            if "context" in params:  # the per-subtask switch's name in the first risk files
                params["per_subtask"] = params.pop("context")
            r = cls(**params)
            r.keys_ = np.array([str(k) for k in doc["keys"]], dtype=object)
            r.context_ = dict(doc.get("context") or {})
            r.units_ = {str(k): str(v) for k, v in doc.get("units", {}).items()}
            r.n_runs_, r.n_failures_ = int(doc["n_runs"]), int(doc["n_failures"])
            rules = [(str(rule["failure"]), [(str(c["key"]), float(c["excess_ge"])) for c in rule["all"]])
                     for rule in doc["rules"]]
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"{where}: malformed failure-risk model: {err!r}") from None
        unknown = {k for _, rule in rules for k, _ in rule} - set(r.keys_.tolist())
        if unknown:
            raise ModelError(f"{where}: rules name unknown keys {sorted(unknown)}")
        return r.set_rules(rules)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the JSON atomically (``path.part``, then rename); replaces an earlier file."""
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=1), overwrite=True)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FailureRisk:
        return cls.from_dict(read_json(path, "risk model"), where=str(path))


__all__ = ["RISK_FORMAT", "RISK_FORMATS", "FailureRisk", "RiskAlarm", "excess_features", "margin_key", "record_setting"]
