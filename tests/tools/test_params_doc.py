
from paths import ROOT

from autopilot.params import PARAM_SPECS, ParamTable
from tools.params_doc import parameters_markdown

DOC = ROOT / "docs" / "parameters.md"


def test_docs_parameters_md_is_generated_from_the_table():
    assert DOC.read_text() == parameters_markdown(), "regenerate: pitchloop params --markdown > docs/parameters.md"


def test_every_parameter_default_is_inside_its_own_range_and_names_fit_mavlink():
    table = ParamTable()
    for p in PARAM_SPECS:
        assert p.lo <= p.default <= p.hi, p.name
        assert len(p.name) <= 16, p.name
        assert table[p.name] == p.default
