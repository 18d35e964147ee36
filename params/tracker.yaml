# Parameters of tadf-tracker (tadf_tracker node); docs/interfaces.md documents each one.
/**:
  ros__parameters:
    grid.rows: 32
    grid.cols: 32
    grid.margin_px: 8.0
    backend: lucas_kanade
    cotracker3.checkpoint: ""
    cotracker3.device: auto
    cotracker3.height: 384
    cotracker3.width: 512
    cotracker3.visibility_threshold: 0.5
    lk.window_px: 21
    lk.pyramid_levels: 2
    lk.iterations: 10
    lk.fb_threshold_px: 1.0
    lk.mask_dilation_px: 5
    lk.masked_reacquisition: true
    inputs.use_mask: true
    inputs.instrument_detection: when_no_mask
    inputs.rectify: true
    instruments.max_saturation: 0.27
    transport.image: raw
    transport.mask: raw
    inputs.use_camera_info: true
    publish_heatmap: true
    heatmap.publish_rate_hz: 10.0
    worker.queue_size: 4
    worker.max_wait_s: 0.1
    worker.blas_threads: 1
    diagnostics_period_s: 1.0
    qos.reliability: best_effort
    qos.depth: 5
    sync.queue_size: 10
    sync.slop_s: 0.01
    sync.warn_after_s: 3.0
    lifecycle.autostart: true
