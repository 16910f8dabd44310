"""The configuration reference is generated from the schema, and the committed one is current."""

from companion.config import CameraConfig, Mission, VehicleConfig, parse_model
from companion.reference import example_yaml, reference_markdown

from .conftest import REPO


def test_the_committed_reference_is_what_the_schema_gives():
    committed = (REPO / "docs" / "configuration.md").read_text()
    assert committed == reference_markdown(), "run: companion reference --out docs/configuration.md"


def test_every_field_is_documented():
    for model in (Mission, VehicleConfig, CameraConfig):
        stack = [model]
        while stack:
            m = stack.pop()
            for name, info in m.model_fields.items():
                assert info.description, f"{m.__name__}.{name} has no description"
                ann = info.annotation
                if isinstance(ann, type) and hasattr(ann, "model_fields"):
                    stack.append(ann)


def test_each_commented_example_is_a_valid_file(tmp_path):
    import yaml

    for model in (Mission, VehicleConfig, CameraConfig):
        text = example_yaml(model)
        data = yaml.safe_load(text)
        assert parse_model(model, data, tmp_path / "example.yaml") is not None
        assert text.count("\n# ") + text.startswith("# ") >= 3  # the meanings are there, as comments
