"""End-to-end with MLflow on: a tiny `dvc repro` logs one parent run with a child per variant, registers
and promotes; a cached rerun logs nothing; a changed setting adds versions and keeps the rules."""

import json

import pytest
import yaml

from helpers.pipeline import dvc, make_pipeline_repo, tiny_params_dict

PATTERNS = ["missing-2-4", "missing-1-2-3"]


@pytest.mark.slow
def test_tracked_pipeline_parent_children_registry(tmp_path):
    from mlflow import MlflowClient

    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    (tmp_path / "store").mkdir()
    # guard off: 1-epoch networks may lose to MMSE (the guard has its own tests in unit/test_registry.py)
    params = tiny_params_dict(
        {"tracking": {"enabled": True, "uri": uri, "experiment": "tiny"}, "promote": {"guard": False}}
    )
    repo = make_pipeline_repo(tmp_path / "repo", params)
    dvc(repo, "repro")

    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp = client.get_experiment_by_name("tiny")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    networks = [r for r in children if "libeamsnet.family" not in r.data.tags]
    families = [r for r in children if "libeamsnet.family" in r.data.tags]
    assert len(parents) == 1 and len(networks) == len(PATTERNS) and len(families) == 2 * len(PATTERNS)
    assert {c.data.tags["mlflow.parentRunId"] for c in children} == {parents[0].info.run_id}
    for c in networks:
        m = c.data.metrics
        assert {"test_vaf", "test_rmse_pct", "val_r2", "test_ls4_vaf", "test_mmse_rmse"} <= set(m)
        assert c.data.params["train.epochs"] == "1"
        assert len(client.get_metric_history(c.info.run_id, "val_loss")) == 1
    for c in families:  # the families stage: scores, the fit's curve, the importances figure
        assert {"val_rmse", "test_vaf", "test_missing_beam_rmse"} <= set(c.data.metrics)
        assert c.info.run_name == f"{c.data.tags['pattern']} {c.data.tags['libeamsnet.family']}"
        assert len(client.get_metric_history(c.info.run_id, "val_missing_rmse")) > 1
        arts = {a.path for a in client.list_artifacts(c.info.run_id, "importances")}
        assert "importances/importances.png" in arts
    choice = json.loads((repo / "family_models/choice.json").read_text())
    for p in PATTERNS:
        versions = client.search_model_versions(f"name='libeamsnet-{p}'")
        assert sorted(v.tags["family"] for v in versions) == ["gbt", "libeamsnet", "ridge"]
        assert [v.tags["family"] for v in versions if v.tags["val_choice"] == "chosen"] == [choice[p]["chosen"]]
        mv = client.get_model_version_by_alias(f"libeamsnet-{p}", "champion")  # the chosen one: the only candidate
        assert mv.tags["family"] == choice[p]["chosen"] and mv.tags["data_source"] == "simulated"
        runner = client.get_model_version_by_alias(f"libeamsnet-{p}", "challenger")
        assert runner.tags["family"] == choice[p]["runner_up"] and runner.tags["val_choice"] == "runner-up"
    promo = json.loads((repo / "metrics/promotion.json").read_text())
    assert set(promo["patterns"]) == set(PATTERNS)

    # cached: only promote runs (always_changed; its promotion.json now says "unchanged" instead of "first
    # champion", so report, which shows it, follows once), nothing is logged twice; then promote alone
    again = dvc(repo, "repro")
    ran = [ln for ln in again.stdout.splitlines() if ln.startswith("Running stage")]
    assert ran == ["Running stage 'promote':", "Running stage 'report':"]
    assert {r["action"] for r in json.loads((repo / "metrics/promotion.json").read_text())["patterns"].values()} == {
        "unchanged"
    }
    third = dvc(repo, "repro")
    assert [ln for ln in third.stdout.splitlines() if ln.startswith("Running stage")] == ["Running stage 'promote':"]
    assert len(client.search_runs([exp.experiment_id])) == len(runs)

    # a changed setting: new parent, new versions; the champion follows the promotion rules
    params["train"]["epochs"] = 2
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    dvc(repo, "repro")
    runs2 = client.search_runs([exp.experiment_id])
    assert len([r for r in runs2 if "mlflow.parentRunId" not in r.data.tags]) == 2
    for p in PATTERNS:  # three learners per run; of each run's chosen one, the best test VAF is champion
        versions = client.search_model_versions(f"name='libeamsnet-{p}'")
        assert len(versions) == 6
        chosen = [v for v in versions if v.tags["val_choice"] == "chosen"]
        assert len(chosen) == 2
        best = max(chosen, key=lambda v: (float(v.tags["test_vaf"]), -int(v.version)))
        assert client.get_model_version_by_alias(f"libeamsnet-{p}", "champion").version == best.version
