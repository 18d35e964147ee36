# Parameters of tadf-deformation (tadf_deformation node); the README documents each one.
/**:
  ros__parameters:
    points.stride_px: 8
    mesh.stride_px: 4
    mesh.sdf_resolution: 64
    mesh.refresh_iterations: 500
    depth_source: topic
    stereo.num_disparities: 64
    stereo.block_size: 5
    model.enabled: true
    model.use_tracks: true
    model.device: auto
    model.config_file: ""
    model.track_loss_weight: 3.0
    model.width: 64
    model.rays_per_batch: 1024
    model.iterations_per_frame: 0
    model.buffer_frames: 200
    model.takeover_iterations: 300
    model.takeover_agreement_m: 0.001
    model.torch_threads: 1
    model.training_nice: 10
    model.seed: 0
    alert_displacement_m: 0.005
    export.ply_dir: ""
    checkpoint.save_path: ""
    checkpoint.resume_path: ""
    worker.queue_size: 4
    diagnostics_period_s: 1.0
    inputs.use_mask: true
    inputs.instrument_detection: when_no_mask
    instruments.max_saturation: 0.27
    qos.reliability: best_effort
    qos.depth: 5
    sync.queue_size: 10
    sync.slop_s: 0.01
    sync.warn_after_s: 3.0
