"""The outside world: files, logs, simulator, CLI.

This ``__init__`` is the package's entry point: tests, benchmarks and docs import the names below from
``flexbearing.replay``, never from its private modules. The names load lazily (PEP 562): ``import
flexbearing.replay`` imports none of the submodules, so it does not load numba, CasADi, Rerun or MCAP;
the first use of a name imports the submodule that defines it (``_EXPORTS`` maps name -> (submodule,
attribute)). The command line is :func:`flexbearing.replay.cli.main`.

* Strain logs (docs/log-format.md): :func:`open_log` -> :class:`StrainLog`, :class:`StrainLogWriter`,
  :class:`LogMetadata`, :class:`Gauge`, :func:`log_info`, :func:`export_topic_csv`, the ``LogError``
  family; the strain-log schema as ``STRAIN_LOG_*`` / ``strain_log_*``.
* Estimate files: :class:`EstimateWriter`, :class:`CsvEstimateWriter`, :func:`read_estimates`; the
  schema as ``ESTIMATE_*`` / ``estimate_*``.
* Configuration: :func:`read_toml`, :func:`load_bearing`, :class:`ReplayConfig`,
  :func:`load_replay_config`.
* FE results and ring models on disk: :func:`load_fe_results`, :func:`load_ring_model`,
  :func:`default_ring_model`, ...; the built-in FE studies: :func:`ring_study`, :func:`reference_study`,
  :func:`default_truth_models`, :func:`estimator_strain_model`.
* Sensor health and input protection (docs/robustness.md): :func:`check_health` -> :class:`HealthReport`,
  :class:`GaugeMonitor`, :class:`UnusableLogError`; :func:`check_paths`, :class:`OutputPathError`.
* Simulator (docs/simulator.md): :func:`simulate`, :data:`SCENARIOS`, :class:`SimSettings`, ...
* Estimation (the API behind ``flexbearing.estimate``): :func:`estimate` -> :class:`Estimate`,
  :func:`estimate_blocks` -> :class:`EstimateStream`, :func:`calibrate_bearing`.
* Replay and comparison: :func:`replay`, :func:`build_ukf`, :func:`compare`,
  :func:`run_specs`, accuracy statistics (:func:`load_accuracy`, :func:`accuracy_from_csv`, ...).
* Calibration (docs/calibration.md): :func:`calibrate`, :func:`read_calibration`,
  :func:`write_calibration`, :func:`oracle_calibration`.
* Recordings (docs/recordings.md): :class:`RecordingWriter`, :func:`read_recording`,
  :func:`recording_summary`, :func:`recording_properties`, :func:`entity_values`.
* Helpers of the sub-commands used by tests and benchmarks: :func:`parse_load`, :func:`find_sample_logs`,
  :func:`layout_measurement`, :func:`read_segment`, ...
"""

from __future__ import annotations

import importlib as _importlib


def _same(module: str, *names: str) -> dict[str, tuple[str, str]]:
    return {n: (module, n) for n in names}


#: Public name -> (submodule, attribute). Where two submodules define the same name (the two file formats'
#: schemas, say), the public name says which one it is.
_EXPORTS: dict[str, tuple[str, str]] = {
    # strain logs
    **_same(".formats._log", "open_log", "StrainLog", "StrainLogWriter", "LogMetadata", "Gauge", "Gap", "LogInfo",
            "TopicInfo", "StrainBlock", "TopicBlock", "RecoveryInfo", "log_info", "export_topic_csv",
            "DEFAULT_SATURATION_STRAIN", "LogError", "NotMcapError", "TruncatedLogError", "CorruptLogError",
            "CrcMismatchError", "MissingTopicError", "SchemaError", "GaugeCountError", "TimestampError",
            "MissingMetadataError", "TooFewSamplesError", "MAX_SHAFT_SPEED_RAD_S"),
    "STRAIN_LOG_METADATA_NAME": (".formats._log", "METADATA_NAME"),
    "STRAIN_UNITS": (".formats._log", "STRAIN_UNITS"),
    # sensor health; input protection
    **_same(".formats._health", "check_health", "HealthReport", "GaugeMonitor", "StrainSpeed", "UnusableLogError",
            "ball_pass_line"),
    **_same(".formats._paths", "check_paths", "OutputPathError"),
    "STRAIN_LOG_PROTO_PACKAGE": (".formats._proto", "PACKAGE"),
    "STRAIN_LOG_MESSAGES": (".formats._proto", "MESSAGE_CLASSES"),
    "STRAIN_LOG_JSON_SCHEMA": (".formats._proto", "STRAIN_JSON_SCHEMA"),
    "strain_log_descriptor_set": (".formats._proto", "file_descriptor_set_bytes"),
    "strain_log_proto_text": (".formats._proto", "proto_text"),
    # estimate files
    **_same(".formats._estimates", "EstimateChunk", "EstimateWriter", "CsvEstimateWriter", "EstimateFileError",
            "read_estimates", "read_estimates_csv"),
    "ESTIMATE_METADATA_NAME": (".formats._estimates", "METADATA_NAME"),
    "ESTIMATE_PROTO_PACKAGE": (".formats._estimates", "PACKAGE"),
    "ESTIMATE_MESSAGES": (".formats._estimates", "MESSAGE_CLASSES"),
    "ESTIMATE_CSV_COLUMNS": (".formats._estimates", "CSV_COLUMNS"),
    "estimate_csv_header": (".formats._estimates", "csv_header"),
    "estimate_descriptor_set": (".formats._estimates", "file_descriptor_set_bytes"),
    "estimate_proto_text": (".formats._estimates", "proto_text"),
    # writing files: temporary name, fsync, rename; the one JSON encoder
    **_same(".formats._atomic", "AtomicFile", "atomic_write", "json_default", "remove_stale_partials",
            "partial_prefix"),
    # configuration
    **_same(".formats._config", "read_toml", "load_bearing", "load_instrumented_bearing", "as_instrumented"),
    # import of rig and vehicle data (CSV, MDF4)
    **_same(".formats._import", "import_log", "read_channel_map", "LogImportError", "ImportReport"),
    # FE results, ring models, the built-in FE studies
    **_same(".formats._ringfile", "FEResults", "RingFileError", "save_fe_results", "load_fe_results", "save_ring_model",
            "load_ring_model", "default_ring_path", "default_ring_model"),
    **_same(".simulator._truth", "ring_study", "reference_study", "estimator_strain_model", "default_truth_models",
            "default_layout_from", "ring_study_settings", "reference_study_settings", "run_study", "ring_model",
            "study_key", "external_results"),
    # simulator
    **_same(".simulator._simulate", "simulate", "SCENARIOS", "Scenario", "scenario", "SimSettings", "SimResult",
            "DeviationSpec", "Deviations", "DeviatedBearing", "SensorSpec", "Sensor", "SlipSpec", "FaultSpec",
            "AntiAlias", "CapacityError", "TruthModel", "TruthModels", "draw_deviations", "draw_sensor",
            "slip_function", "shortcut_error"),
    # replay, MHE replay, comparison, accuracy
    **_same(".pipeline._replay", "ReplayConfig", "load_replay_config", "build_ukf", "default_strain_model",
            "file_sha256", "MODEL_ERROR_LOADS"),
    **_same(".pipeline._pipeline", "replay", "estimate", "estimate_blocks", "resolve_inputs", "Estimate",
            "EstimateStream", "EmptyRunError"),
    **_same(".views._compare", "compare", "CompareError", "Comparison", "RunSpec", "run_specs", "pool_accuracy",
            "mhe_available", "rrd_available"),
    "ACCURACY_LOAD_NAMES": (".pipeline._accuracy", "LOAD_NAMES"),
    **_same(".pipeline._accuracy", "FULL_SCALE", "CsvColumnError", "LoadAccuracy", "TruthStream", "accuracy_from_csv",
            "load_accuracy", "truth_at", "nees", "anees", "anees_band", "nis_stats", "whiteness"),
    # calibration
    **_same(".pipeline._calibrate", "calibrate", "calibrate_bearing", "oracle_calibration"),
    **_same(".formats._calfile", "read_calibration", "write_calibration", "calibration_from_table"),
    # recordings
    **_same(".views._rrd", "RecordingWriter"),
    **_same(".views._inspect", "RecordingError", "Recording", "read_recording", "entity_values", "write_entity_csv"),
    "recording_summary": (".views._inspect", "summary"),
    "recording_properties": (".views._inspect", "properties"),
    # validation against the paper (flexbearing validate)
    **_same(".pipeline._validate", "run_validation", "run_case", "CaseResult"),
    # helpers of the sub-commands (tests, benchmarks)
    **_same(".commands._cli_solve", "parse_load", "loads_vector"),
    **_same(".commands._cli_demo", "SAMPLE_LOGS", "find_sample_logs", "output_base"),
    **_same(".views._observability", "read_layout", "layout_measurement", "fe_gauge_names"),
    "RIG_CASE_1_LOADS": (".views._observability", "RIG_CASE_1"),
    "DEFAULT_RING_SHAPES": (".commands._cli_ring", "DEFAULT_M"),
    "DEFAULT_RING_ORDER": (".commands._cli_ring", "DEFAULT_K"),
    **_same(".views._bench", "BENCH_UKF", "read_segment", "time_fast_path", "build_hour_log", "hour_replay"),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """PEP 562: import the submodule that defines ``name`` on first use, then cache the value here."""
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(_importlib.import_module(module, __name__), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
