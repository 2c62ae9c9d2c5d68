"""The design methods (plug-ins of mecc_nlp.driver) and the start search they share."""
