"""The only part of ``aligner`` that does I/O: configuration files, command line, output."""
