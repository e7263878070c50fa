"""Pure geometric functions: camera maps, rigid transforms, warping."""
