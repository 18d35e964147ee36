# diagnostic_aggregator analyzers for tadf_ros: one group per node, whatever its namespace.
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file \
#     $(ros2 pkg prefix tadf_ros)/share/tadf_ros/params/diagnostics_analyzers.yaml
analyzers:
  ros__parameters:
    path: Aggregation
    tadf_tracker:
      type: diagnostic_aggregator/GenericAnalyzer
      path: tadf_ros tracker
      contains: ['tadf_tracker: tracking']
    tadf_deformation:
      type: diagnostic_aggregator/GenericAnalyzer
      path: tadf_ros deformation
      contains: ['tadf_deformation: deformation']
