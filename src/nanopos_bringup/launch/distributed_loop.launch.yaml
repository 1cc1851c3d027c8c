# The same loop distributed: every node its own process, lockstep over DDS one sample per exchange
# (slow by nature; see bench/dds_lockstep.py).
#   nanopos launch nanopos_bringup distributed_loop.launch.yaml scheme:=di duration_s:=0.02
launch:
  - arg: {name: scheme, default: di, description: "integral | ppf | irc | iff | psd | di | mrc | pi | pi2 | feedforward | rc"}
  - arg: {name: preset, default: table_3_1}
  - arg: {name: duration_s, default: "0.02"}
  - arg: {name: axis, default: x}
  - node:
      pkg: nanopos_plant
      exec: stage
      name: stage
      on_exit: shutdown       # the stage ends the run (duration_s); the others follow
      param:
        - {name: preset, value: "$(var preset)"}
        - {name: axis, value: "$(var axis)"}
        - {name: duration_s, value: "$(var duration_s)"}
  - node:
      pkg: nanopos_plant
      exec: trajectory
      name: trajectory
      param:
        - {name: axis, value: "$(var axis)"}
  - node:
      pkg: nanopos_control
      exec: "$(var scheme)_controller"
      name: "$(var scheme)_controller"
      param:
        - {from: "$(find-pkg-share nanopos_bringup)/config/$(var scheme).yaml"}
        - {name: axis, value: "$(var axis)"}
