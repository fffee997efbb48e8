# Ground station + built-in PX4 emulator. Default command: the headless demo flight on the emulator.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY groundstation ./groundstation
COPY sim_stub ./sim_stub
COPY missions ./missions
# numba kernels compiled into the image: the emulator's physics, the safety filter's rows (compiled on import)
RUN pip install --no-cache-dir . && python -c "import groundstation.core.safety_rows; from sim_stub.kinematics import compile_kernels; compile_kernels()"
CMD ["groundstation", "fly", "missions/demo.yaml", "--sim"]
