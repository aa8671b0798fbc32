"""Udacity data: the bagdump CSV export's format and writers, WGS84 geodesy, the export and bag importers."""
