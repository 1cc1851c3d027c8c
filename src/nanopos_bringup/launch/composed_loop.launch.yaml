# A closed loop composed in one process (the default mode): stage + trajectory + one controller.
#   nanopos launch nanopos_bringup composed_loop.launch.yaml scheme:=mrc duration_s:=0.5
# Runs unchanged with `ros2 launch` on a full ROS 2 install.
launch:
  - arg: {name: scheme, default: di, description: "integral | ppf | irc | iff | psd | di | mrc | pi | pi2 | feedforward | rc"}
  - arg: {name: preset, default: table_3_1, description: "stage preset name or stage YAML file"}
  - arg: {name: duration_s, default: "0.0", description: "simulated seconds (0: until stopped)"}
  - arg: {name: axis, default: x}
  - node:
      pkg: nanopos_bringup
      exec: loop            # no `name:` here: a name would remap every node of the container
      param:
        - {name: nodes, value: [stage, trajectory, "$(var scheme)_controller"]}
        - {name: duration_s, value: "$(var duration_s)"}
        - {from: "$(find-pkg-share nanopos_bringup)/config/$(var scheme).yaml"}
      ros_args: "-p preset:=$(var preset)"   # only the stage declares `preset`
