"""The paper's simulation study (Sections 4-5): scenarios, disturbances, metrics, figures."""
