"""benchmarks.host: the machine and package versions a benchmark's report names."""

import os

import numpy as np

from benchmarks.host import cpu_model, host_summary, package_version


def test_package_version_reads_the_installed_distribution_and_none_for_a_missing_one():
    assert package_version("numpy") == np.__version__
    assert package_version("no-such-distribution-mjx-peg") is None


def test_the_host_summary_names_the_cpu_its_cores_and_the_load():
    summary = host_summary()
    assert summary["cpu"] == cpu_model() and summary["cpu"].strip()
    assert summary["cores"] == os.cpu_count()
    assert len(summary["load_average"]) == 3 and all(x >= 0 for x in summary["load_average"])
