FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY planning ./planning
COPY service ./service
COPY clients ./clients
COPY bench ./bench
RUN pip install --no-cache-dir .
ENV LODESTAR_DATA_DIR=/data
VOLUME /data
EXPOSE 8000 7447
CMD ["lodestar", "serve", "--host", "0.0.0.0", "--port", "8000"]
