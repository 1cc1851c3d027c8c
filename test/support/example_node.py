"""A minimal NanoposNode for the CLI tests: one validated gain, one read-only sample rate."""
from nanopos_plant.nodes.common import NanoposNode, ParameterSpec, run_node


class ExampleNode(NanoposNode):
    def __init__(self) -> None:
        super().__init__("example_controller", [
            ParameterSpec("integral_gain", 1000.0, "integral gain k_i", "1/s", 0.0, 5.0e4),
            ParameterSpec("sample_rate_hz", 1.0e5, "loop sample rate", "Hz", 1.0, 1.0e6, read_only=True),
            ParameterSpec("filter_cutoff_hz", 300.0, "filter cut-off", "Hz", 1.0, 5.0e4),
        ])
        self.applied = dict(self.parameter_values())
        self.get_logger().info("example node ready")

    def validate_parameters(self, values):
        # A cross-parameter rule, like a closed-loop check: the gain must stay below 20·f_c.
        if values["integral_gain"] > 20.0 * values["filter_cutoff_hz"]:
            raise ValueError(
                f"integral_gain {values['integral_gain']:g} makes the loop unstable with "
                f"filter_cutoff_hz {values['filter_cutoff_hz']:g}: closed-loop pole in the right half-plane")


if __name__ == "__main__":
    raise SystemExit(run_node(ExampleNode))
