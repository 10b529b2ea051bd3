"""Calibration procedures (thesis 3.5, 3.6, 4.1.2.2, 4.6.2–4.6.5, A.7, A.8) and their records."""

from .record import CalibrationEntry, CalibrationRecord, CalibrationRecordError

__all__ = ["CalibrationEntry", "CalibrationRecord", "CalibrationRecordError"]
