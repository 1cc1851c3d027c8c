"""The HTML report opened the way a person opens it (issue 12, item 6): headless Chromium (installed
by scripts/install_chromium.sh when missing) loads it; no console errors, no broken image, and the
screenshot is not blank. The checker itself is checked against a page that is broken on purpose."""
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nanopos_tools.analysis import analyze_bag, compare_bags
from nanopos_tools.analysis.browser import check_page
from nanopos_tools.bags.synthetic import SyntheticConfig, write_synthetic_bag

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def chromium():
    result = subprocess.run(["bash", str(REPO / "scripts" / "install_chromium.sh")], capture_output=True, text=True,
                            timeout=900)
    assert result.returncode == 0, f"chromium could not be installed:\n{result.stderr}"
    return result.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    write_synthetic_bag(root / "triangle", 0.5)
    write_synthetic_bag(root / "prbs", 0.5, SyntheticConfig(kind="prbs"))
    single = analyze_bag(root / "triangle").report_path
    comparison = compare_bags([root / "triangle", root / "prbs"], out_dir=root / "cmp").report_path
    return single, comparison


def _not_blank(png: Path) -> float:
    import matplotlib.image

    pixels = matplotlib.image.imread(str(png))[..., :3]
    ink = np.mean(np.any(pixels < 0.9, axis=-1))  # share of pixels that are not (near) white
    assert pixels.std() > 0.05, "screenshot is a flat colour"
    return float(ink)


@pytest.mark.parametrize("which", ["single", "comparison"])
def test_report_loads_without_errors_or_broken_images(chromium, reports, which, tmp_path):
    page = reports[0] if which == "single" else reports[1]
    shot = tmp_path / f"{which}.png"
    seen = check_page(page, shot, chromium=chromium)
    assert seen.console_errors == []
    assert seen.images and seen.broken_images == []
    assert all(image["naturalWidth"] > 300 for image in seen.images)
    assert seen.title.startswith("nanopos")
    assert _not_blank(shot) > 0.02  # a blank page has none; text, tables and plots here cover ~4-8 %


def test_checker_sees_console_errors_and_broken_images(chromium, tmp_path):
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><title>broken</title></head><body>'
                    '<img src="missing.png" alt="a"><img src="data:image/png;base64,AAAA" alt="b">'
                    '<script>console.error("deliberate")</script></body></html>')
    seen = check_page(page, chromium=chromium)
    assert len(seen.broken_images) == 2
    assert any("deliberate" in e for e in seen.console_errors)
    assert any("ERR_FILE_NOT_FOUND" in e for e in seen.console_errors)
