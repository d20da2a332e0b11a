"""The machine a benchmark names: "AMD EPYC" covers CPUs whose speeds differ for the same code."""

from auvjax.studies.bench import cpu_model

EPYC_ZEN3 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 avx fma avx2 bmi2

processor\t: 1
model name\t: something else
"""

XEON = """processor\t: 0
cpu family\t: 6
model\t\t: 106
model name\t: Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz
flags\t\t: avx avx2 avx512f avx512dq
"""


def test_the_cpu_is_named_with_its_generation_and_its_widest_vector_instructions():
    assert cpu_model(EPYC_ZEN3) == "AMD EPYC 7B13 (family 25, model 1; AVX2)"  # the first CPU's
    assert cpu_model(XEON) == "Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz (family 6, model 106; AVX-512)"
    assert cpu_model("model name\t: Some CPU\n") == "Some CPU"
    assert cpu_model("cpu family\t: 6\nmodel name\t: Some CPU\n") == "Some CPU (family 6)"
    assert cpu_model("processor\t: 0\nBogoMIPS\t: 50.00\n") is None  # an ARM machine: the caller falls back
