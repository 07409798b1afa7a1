"""tools/export_rule.py: the export rule's conditions from two models' evaluation rows."""

import pytest

import export_rule


def rows(l2, fnc, net_fnc=0.88):
    """Rows of evaluate.py's table for one model: refined l2 / FNC per (split, handles), network FNC."""
    out = {}
    for (split, handles), (l2_, fnc_) in zip([(s, h) for s in export_rule.SPLITS for h in export_rule.HANDLES],
                                             zip(l2, fnc)):
        out[(split, handles, "refine")] = {"l2": l2_, "fnc": fnc_}
        out[(split, handles, "model")] = {"l2": 2 * l2_, "fnc": net_fnc}
    return out


# The fork's evaluation (docs/MODEL.md, session 22): val-real better, val 1.064x the default's.
DEFAULT = rows([0.850e-3, 2.086e-3, 2.779e-3, 13.647e-3], [0.9800, 0.9724, 0.9707, 0.9327], 0.8752)


def test_the_fork_fails_on_synthquad_val_and_keeps_the_default():
    fork = rows([0.924e-3, 2.201e-3, 2.316e-3, 13.461e-3], [0.9800, 0.9717, 0.9726, 0.9338], 0.8819)
    checks, replace = export_rule.verdict(DEFAULT, fork, network_fnc=True)
    assert [ok for _, ok, _ in checks] == [True, False, True, True] and not replace
    assert "1.064x" in checks[1][2]


def test_every_condition_can_fail_alone_and_all_holding_replaces():
    good = rows([0.860e-3, 2.090e-3, 2.5e-3, 13.0e-3], [0.9795, 0.9724, 0.9710, 0.9330], 0.8800)
    assert export_rule.verdict(DEFAULT, good, network_fnc=True)[1]
    worse_real = rows([0.860e-3, 2.090e-3, 2.9e-3, 13.647e-3], [0.9795, 0.9724, 0.9710, 0.9330], 0.8800)
    rough = rows([0.860e-3, 2.090e-3, 2.5e-3, 13.0e-3], [0.9785, 0.9724, 0.9710, 0.9330], 0.8800)
    flat_net = rows([0.860e-3, 2.090e-3, 2.5e-3, 13.0e-3], [0.9795, 0.9724, 0.9710, 0.9330], 0.8752)
    for model, failing in ((worse_real, 0), (rough, 2), (flat_net, 3)):
        checks, replace = export_rule.verdict(DEFAULT, model, network_fnc=True)
        assert [i for i, (_, ok, _) in enumerate(checks) if not ok] == [failing] and not replace
    assert export_rule.verdict(DEFAULT, flat_net)[1]  # (d) only when asked for


def test_the_cli_needs_one_candidate():
    with pytest.raises(SystemExit):
        export_rule.parse_args([])
    with pytest.raises(SystemExit):
        export_rule.parse_args(["--run-dir", "r", "--candidate", "m.safetensors"])
    assert export_rule.parse_args(["--run-dir", "r"]).export_from == "best"
