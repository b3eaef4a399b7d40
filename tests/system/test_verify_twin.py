"""The decay records judged on two copies of the runtime observer: their difference carries no noise, so each of its
steps is the certified linear step, and the records are judged with the sensor noise on."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

from hybridcert.certificates.verification import twin as tw
from hybridcert.certificates.verification import verify as vf
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer.gainfile import as_gain_document
from hybridcert.observer.runtime import HybridStateObserver
from tests.support import cached_plant, default_gain_dict, default_gain_document

DECAY_FAMILIES = ("detection", "estimation", "estimation_loaded")


@functools.cache
def _columns(scenario: str, noise: bool, duration_s: float = 5.0) -> dict[str, np.ndarray]:
    result = simulate(cached_plant("default"), get_scenario(scenario, duration_s=duration_s))
    return measure(result, load_params().sensors, seed=3, noise=noise).columns


@functools.cache
def _twin(scenario: str, noise: bool) -> tw.TwinSteps:
    doc = default_gain_document()
    return tw.twin_steps(HybridStateObserver(doc), _columns(scenario, noise),
                         bases={label: doc.modes[label].W for label in doc.modes})


def _record(doc, rid: str):
    return next(r for r in doc.certificates if r.id == rid)


@pytest.mark.parametrize("noise", [False, True])
def test_the_copies_generator_difference_follows_the_certified_recursion_exactly(noise):
    """An independent step: after = (A - L C) before for each generator, at every comparable sample."""
    doc = default_gain_document()
    twin = _twin("tip-out", noise)
    for name, label in (("contact_generator", "positive_contact"), ("traverse_generator", "traverse")):
        g = doc.modes[label].detection_discrete
        use = twin.comparable[name]
        assert use.sum() == use.size - 1  # every step but the first sample's
        predicted = twin.before[name][use] @ (g.A - g.L @ g.C).T
        scale = np.linalg.norm(twin.before[name][use], axis=1, keepdims=True)
        assert np.max(np.abs(predicted - twin.after[name][use]) / scale) < 1e-7


def test_the_copies_estimator_difference_is_the_steady_loop_where_comparable():
    """At the comparable steady steps (blend 0) of a contact mode, the difference of the estimator of the file's own
    model (run beside the output one, which runs the identified inertia's model) follows the file's ``A - G C``."""
    doc = default_gain_document()
    twin = _twin("sine", True)
    label = "positive_contact"
    e = doc.modes[label].estimation_discrete
    use = twin.comparable["nominal_estimate"] & (twin.mode == label) & ~twin.entry & (twin.blend == 0.0)
    assert use.sum() > 1000
    before, after = twin.before["nominal_estimate"][use], twin.after["nominal_estimate"][use]
    predicted = before @ (e.A - e.G @ e.C).T
    assert np.max(np.linalg.norm(predicted - after, axis=1) / np.linalg.norm(before, axis=1)) < 1e-7


@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_every_decay_record_that_the_run_reaches_holds_with_noise_and_is_tight(scenario):
    res = vf.verify(default_gain_dict(), load_params(), get_scenario(scenario), noise=True, seed=0,
                    plant=cached_plant("default"))
    decay = [c for c in res.certificates if c.kind == "decay"]
    judged = [c for c in decay if c.details.get("twin_judged")]
    # the generators on every run, the steady estimators of the modes the run stays in, the identified inertia's
    assert {c.id for c in judged} >= {"decay/detection/discrete/positive_contact", "decay/detection/discrete/traverse",
                                      "motor_inertia/decay/positive_contact", "motor_inertia/decay/negative_contact"}
    for c in judged:
        assert c.verdict == vf.HOLDS, (c.id, c.note)
        r = c.details["certified_contraction"]
        assert c.details["twin_worst_ratio"] <= c.details["twin_allowed_ratio"], c.id
        if c.details["twin_steps"] >= 500:
            # over a long stay the difference turns to the slowest direction: the worst step ratio is within 5 %
            # of r (the copies measure the certified step itself, with no slack to hide in)
            assert c.details["twin_worst_ratio"] >= 0.95 * r, c.id
    for c in decay:
        assert c.verdict in (vf.HOLDS, vf.NOT_JUDGED), (c.id, c.note)


def test_a_decay_claim_faster_than_the_runtime_is_violated_with_noise_on():
    """A record claiming r = 0.25 for a generator whose steps reach 0.30: the noisy run's copies measure it."""
    bad = default_gain_dict()
    rid = "decay/detection/discrete/traverse"
    rec = next(r for r in bad["certificates"] if r["id"] == rid)
    rec["data"]["contraction"] = 0.25
    doc = as_gain_document(bad)
    result = simulate(cached_plant("default"), get_scenario("tip-out", duration_s=3.5))
    m = measure(result, load_params().sensors, seed=0, noise=True)
    observed, x_hat, _ = vf.run_observer(doc, m.columns)
    run = vf.sample_run(result, m, load_params(), doc, observed, x_hat)
    from dataclasses import replace
    run = replace(run, twin=tw.twin_steps(HybridStateObserver(doc), m.columns))
    verdict = next(c for c in vf.evaluate(doc, run)[0] if c.id == rid)
    assert verdict.verdict == vf.VIOLATED
    assert verdict.details["twin_worst_ratio"] > 0.3 > 0.25 and not verdict.details["fit_judged"]


def test_a_runtime_gain_times_twenty_is_measured_violated_by_the_copies():
    """The steady contact gain the runtime runs x20 (the record keeps its own copy): the record comparison makes it
    'assumption not met', and the copies measure the steps of the gain that runs, which break the promise."""
    bad = default_gain_dict()
    for label in ("positive_contact", "negative_contact"):
        e = bad["modes"][label]["estimation_discrete"]
        e["G"] = (20.0 * np.asarray(e["G"])).tolist()
    res = vf.verify(bad, load_params(), get_scenario("sine", duration_s=3.0), noise=True, seed=0,
                    plant=cached_plant("default"))
    c = res.verdict("decay/estimation/discrete/positive_contact")
    assert c.verdict == vf.ASSUMPTION_NOT_MET
    assert "runtime_runs_record" in [a.name for a in c.failed_assumptions]
    assert not c.details["twin_kept"]  # what the copies measured breaks the promise too
    assert c.details["twin_worst_ratio"] > 1.0  # the loop that runs is unstable


def test_the_copies_restart_their_difference_and_rarely_diverge_on_the_default_scenarios():
    for scenario in ("tip-out", "sine"):
        twin = _twin(scenario, True)
        assert twin.divergences <= 3  # decisions a knife edge away: the second copy is replaced, the step left out
        assert twin.restarts > 0  # the generators' difference decays below the floor in a few samples
        for name in tw.RECURSIONS:
            d = np.linalg.norm(twin.before[name][twin.comparable[name]], axis=1)
            assert np.all(d > 0)


def test_recursion_states_are_views_and_last_update_names_the_gain():
    doc = default_gain_document()
    obs = HybridStateObserver(copy.deepcopy(doc))
    cols = _columns("tip-out", False, 0.2)
    obs.step(*(float(cols[n][0]) for n in ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")))
    mode, entry, blend = obs.last_update
    assert mode == "positive_contact" and entry and blend == 0.0  # the first sample runs the entry schedule
    views = obs.recursion_states()
    views["estimate"][0] += 1.0
    assert obs.x[0] == views["estimate"][0]


def test_without_the_motor_inertia_the_estimate_and_its_nominal_are_one_state():
    """A file without the motor inertia section: one estimator, followed under both names, its difference the
    file's own steady loop ``A - G C``."""
    d = default_gain_dict()
    d.pop("motor_inertia")
    d["spec"]["motor_inertia_identification"] = False
    doc = as_gain_document(d)
    twin = tw.twin_steps(HybridStateObserver(doc), _columns("sine", True),
                         bases={label: doc.modes[label].W for label in doc.modes})
    assert np.array_equal(twin.before["estimate"], twin.before["nominal_estimate"])
    e = doc.modes["positive_contact"].estimation_discrete
    use = twin.comparable["estimate"] & (twin.mode == "positive_contact") & ~twin.entry & (twin.blend == 0.0)
    assert use.sum() > 1000
    before, after = twin.before["estimate"][use], twin.after["estimate"][use]
    predicted = before @ (e.A - e.G @ e.C).T
    assert np.max(np.linalg.norm(predicted - after, axis=1) / np.linalg.norm(before, axis=1)) < 1e-7
