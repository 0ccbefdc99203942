hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: results/placement_probe/pose_servo
    subdir: ${env.part}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: null
  overrides:
    hydra:
    - hydra.sweep.dir=results/placement_probe/pose_servo
    - hydra.sweep.subdir=${env.part}
    - hydra.output_subdir=null
    - hydra.mode=MULTIRUN
    task:
    - policy=pose_servo
    - uncertainty=realistic
    - env.pixels=false
    - env.target_error_mm=0
    - env.target_error_deg=0
    - env.grasp_noise_mm=0
    - env.grasp_noise_deg=0
    - env.part=part1,part2,part3,part4,part5,part6,part7
    - eval.trials=20
    - eval.test_cases=[1]
  job:
    name: evaluate
    chdir: false
    override_dirname: env.grasp_noise_deg=0,env.grasp_noise_mm=0,env.part=part1,part2,part3,part4,part5,part6,part7,env.pixels=false,env.target_error_deg=0,env.target_error_mm=0,eval.test_cases=[1],eval.trials=20,policy=pose_servo,uncertainty=realistic
    id: ???
    num: ???
    config_name: evaluate
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/configs
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      eval: default
      policy: pose_servo
      uncertainty: realistic
      env: insertion
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
env:
  part: part1
  board: null
  pixels: false
  image_size: 64
  grasp_noise_mm: 0
  grasp_noise_deg: 0
  target_error_mm: 0
  target_error_deg: 0
  pose_noise_mm: 0.03
  pose_noise_deg: 0.02
  wrench_noise_n: 0.1
  wrench_noise_nmm: 5.0
  camera_fovy_deg: 30.0
  camera_tilt_deg: 45.0
policy:
  _target_: peginsert.components.baselines.PoseServo
  _partial_: true
  align_tol_mm: 0.2
  align_tol_deg: 0.5
  force_target_n: 2.0
  force_kp: 0.5
  force_ki: 0.5
  position_gain: 1.0
eval:
  trials: 20
  test_cases:
  - 1
  seed: 0
  parts: null
  boards: null
  progress: true
  workers: 1
  record_video: true
method_name: null
