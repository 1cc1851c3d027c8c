"""Analysis of recorded runs (no ROS needed): tracking metrics as in Tables 3.8 and 4.5, the error
spectrum with odd-harmonic markers, the reference-to-displacement map, control input against the
amplifier limits, parameter estimates, loop statistics and the empirical T and S; PNG figures,
a self-contained HTML report and a JSON of the metrics; several runs side by side.

    from nanopos_tools.analysis import analyze_bag, compare_bags
    result = analyze_bag("bags/run1")          # → result.metrics, result.report_path
"""
from nanopos_tools.analysis.analyze import (
    AnalysisResult,
    ComparisonResult,
    analyze_bag,
    analyze_run,
    compare_bags,
    default_skip_s,
)
from nanopos_tools.analysis.metrics import (
    AMPLIFIER_LIMIT_V,
    FrequencyResponse,
    InputMetrics,
    TrackingMetrics,
    error_psd,
    frequency_response,
    fundamental_frequency,
    harmonic_levels,
    input_metrics,
    odd_harmonics,
    tracking_metrics,
)
from nanopos_tools.analysis.run import AnalysisError, RunData, load_run

__all__ = ["AMPLIFIER_LIMIT_V", "AnalysisError", "AnalysisResult", "ComparisonResult", "FrequencyResponse",
           "InputMetrics", "RunData", "TrackingMetrics", "analyze_bag", "analyze_run", "compare_bags", "default_skip_s",
           "error_psd", "frequency_response", "fundamental_frequency", "harmonic_levels", "input_metrics",
           "load_run", "odd_harmonics", "tracking_metrics"]
