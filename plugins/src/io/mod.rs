//! Point-cloud file formats and the result writer.
