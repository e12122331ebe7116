"""Each fact once (issue 22): a configuration field's meaning is its comment in the shipped
parameter file, and both the dataclass docstrings (``Attributes``) and the ROS parameter
descriptions are built from that one text (:func:`darkhole_ros.config_schema.documented`)."""

import dataclasses
import pydoc
import typing
from pathlib import Path

import pytest

import darkhole_ros.optics.config as optics_config
import darkhole_ros.rl.config as rl_config
import darkhole_ros.wfsc.config as wfsc_config
from darkhole_ros.config_schema import (
    DOCUMENTED,
    _type_name,
    attributes_section,
    parameter_comments,
    shipped_config,
)

# the configuration dataclasses the shipped files do not describe, and why
UNDOCUMENTED = {rl_config.SacConfig: "SB3's own SAC arguments (a dict) and the two sections documented below"}


def attributes(doc: str) -> dict[str, tuple[str, str]]:
    """``{field: (type, text)}`` of the numpydoc ``Attributes`` section of a docstring."""
    entries: list[tuple[str, str, list[str]]] = []
    for line in doc.split("\nAttributes\n----------\n", 1)[1].splitlines():
        if not line.strip():
            break
        if line.startswith("    "):
            entries[-1][2].append(line.strip())
        else:
            entries.append((*line.split(" : "), []))
    return {name: (kind, " ".join(words)) for name, kind, words in entries}


def config_dataclasses() -> list[type]:
    return [value for module in (optics_config, wfsc_config, rl_config) for value in vars(module).values()
            if dataclasses.is_dataclass(value) and value.__module__ == module.__name__]


def test_every_configuration_dataclass_is_documented_from_its_shipped_file():
    classes = config_dataclasses()
    assert {cls for cls in classes if cls not in UNDOCUMENTED} == set(DOCUMENTED), "decorate it: @documented"
    assert len(DOCUMENTED) == 17  # 9 bench, 5 wfsc, 1 rl, 2 sac sections


@pytest.mark.parametrize("cls", sorted(DOCUMENTED, key=lambda cls: cls.__name__), ids=lambda c: c.__name__)
def test_the_docstring_names_every_field_with_its_type_and_its_comment(cls):
    config_file, section = DOCUMENTED[cls]
    comments = parameter_comments(shipped_config(config_file))
    hints = typing.get_type_hints(cls)
    documented = attributes(cls.__doc__)
    assert list(documented) == [field.name for field in dataclasses.fields(cls)]  # every field, in order
    for name, (kind, text) in documented.items():
        assert kind == _type_name(hints[name]), name
        if dataclasses.is_dataclass(hints[name]):  # a nested section points to its own class
            assert DOCUMENTED[hints[name]] == (config_file, f"{section}.{name}")
            assert f":class:`{hints[name].__name__}`" in text
        else:
            assert text and text == " ".join(comments[f"{section}.{name}"].split()), name
    assert cls.__doc__.splitlines()[0] and not cls.__doc__.startswith("Attributes")  # the class's own summary
    assert "Attributes" in pydoc.render_doc(cls) and f"{name} : {kind}" in pydoc.render_doc(cls)  # help()


def test_fields_left_out_of_a_shipped_file_are_documented_by_their_commented_out_line():
    assert "(gain 0; none when absent)" in attributes(optics_config.TruthConfig.__doc__)["dead_actuators"][1]
    training = attributes(rl_config.TrainingConfig.__doc__)
    assert training["exploration_contrast_power"][1].startswith("initial std ~ C_m ** this")
    # a commented-out line is its own entry, not the start of the next key's comment
    assert training["actor_warmup_steps"][1].startswith("critic-only updates")


def test_the_ros_descriptions_and_the_docstrings_are_the_same_text():
    from darkhole_ros.nodes.params import descriptions

    for cls, (config_file, section) in DOCUMENTED.items():
        if config_file not in ("bench.yaml", "wfsc.yaml"):  # the sections the nodes declare
            continue
        ros = descriptions(section.split(".")[0])
        for name, (_, text) in attributes(cls.__doc__).items():
            if f"{section}.{name}" in ros:
                assert text == " ".join(ros[f"{section}.{name}"].split()), (section, name)
    assert "OPD limit per actuator" in attributes(optics_config.DMConfig.__doc__)["max_stroke"][1]


@dataclasses.dataclass(frozen=True)
class Demo:
    described: int = 1
    left_out: float = 0.0
    bare: str = ""


def demo_file(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "demo.yaml"
    path.write_text("/**:\n  ros__parameters:\n    demo:\n" + body)
    return path


@pytest.mark.parametrize("body", [
    "      described: 1   # what it is\n      # left_out: 0.5  # what it is\n      bare: ''\n",  # no comment
    "      described: 1   # what it is\n      # left_out: 0.5  # what it is\n",  # not in the file at all
])
def test_a_field_without_a_comment_is_refused_in_one_line_naming_it(tmp_path, body):
    path = demo_file(tmp_path, body)
    with pytest.raises(ValueError, match=r"^demo\.bare: no comment in .*demo\.yaml") as error:
        attributes_section(Demo, parameter_comments(path), "demo", path)
    assert "\n" not in str(error.value) and "# bare: example  # comment" in str(error.value)
    body += "      bare: ''   # described at last\n"
    section = attributes_section(Demo, parameter_comments(demo_file(tmp_path, body)), "demo", path)
    assert attributes("x\nAttributes\n----------\n" + section.split("----------\n", 1)[1]) == {
        "described": ("int", "what it is"), "left_out": ("float", "what it is"),
        "bare": ("str", "described at last")}


def test_a_comment_that_names_no_field_is_refused(tmp_path):
    path = demo_file(tmp_path, "      described: 1   # a\n      left_out: 0.0  # b\n      bare: ''  # c\n"
                               "      # retired: 3   # a field that is gone\n")
    with pytest.raises(ValueError, match=r"^demo\.retired: described in .* but no field of Demo$"):
        attributes_section(Demo, parameter_comments(path), "demo", path)


def test_keys_with_a_hyphen_are_parents_as_in_the_zoo_layout(tmp_path):
    path = tmp_path / "zoo.yaml"
    path.write_text("DarkHole-v0:\n  training:\n    # left: 1  # left out\n"
                    "    # the key's own\n    n_envs: 1\n")
    assert parameter_comments(path) == {"DarkHole-v0.training.left": "left out",
                                        "DarkHole-v0.training.n_envs": "the key's own"}
