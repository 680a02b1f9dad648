"""Pictures of a trial (report.pictures) and videos of it (report.video)."""
