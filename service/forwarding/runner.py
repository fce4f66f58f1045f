"""The forwarder: ``driftloc-service forward`` runs :func:`run_forwarder`, a loop that queues the
events of new done logs and sends the deliveries that are due, every ``forward_interval_s`` (at
once again while there is more to do). Any number of forwarders may run against one PostgreSQL
database; on SQLite run one."""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping

import httpx

from service.forwarding.config import Destination, destinations, mqtt_name, webhook_name
from service.forwarding.mqtt import MqttSender
from service.forwarding.outbox import BATCH, Pass, RetryPolicy, Sender, deliver_due, prune_delivered, queue_events
from service.forwarding.overdue import queue_overdue
from service.forwarding.webhook import webhook_sender
from service.polling import poll
from service.services import Services, make_services
from service.settings import Settings

log = logging.getLogger(__name__)


def retry_policy(settings: Settings) -> RetryPolicy:
    return RetryPolicy(settings.forward_retry_base_s, settings.forward_retry_max_s, settings.forward_max_attempts)


class Forwarder:
    """The destinations of ``services.settings`` and a sender for each (one HTTP client, one MQTT
    connection); :meth:`run_once` is one pass, :meth:`run` loops until stopped."""

    def __init__(self, services: Services, senders: Mapping[str, Sender] | None = None) -> None:
        settings = services.settings
        self.services = services
        self.destinations: list[Destination] = destinations(settings)  # raises on a bad configuration
        self.policy = retry_policy(settings)
        self._http = httpx.Client(timeout=settings.forward_timeout_s)
        self._mqtt: MqttSender | None = None
        if senders is None:
            built: dict[str, Sender] = {webhook_name(h): webhook_sender(h, self._http) for h in settings.forward_webhooks}
            if settings.forward_mqtt_url:
                self._mqtt = MqttSender(settings.forward_mqtt_url, settings.forward_mqtt_topic_prefix,
                                        qos=settings.forward_mqtt_qos, timeout_s=settings.forward_timeout_s)
                built[mqtt_name(settings)] = self._mqtt
            senders = built
        self.senders = dict(senders)

    def run_once(self) -> tuple[int, Pass]:
        """Queue the events of new done logs (all of them, batch by batch) and of drifters
        become overdue, then send what is due and drop the deliveries delivered longer ago than
        ``forward_keep_delivered_s``: ``(logs queued, the delivery pass)``."""
        queued = 0
        services, settings = self.services, self.services.settings
        with services.sessions() as session:
            prune_delivered(session, settings.forward_keep_delivered_s)
            while (n := queue_events(session, self.destinations)) > 0:
                queued += n
                if n < BATCH:
                    break
            queue_overdue(
                session, services.registry, self.destinations, grace_s=settings.overdue_grace_s,
                validity=settings.validity, max_horizon_s=settings.prediction_max_horizon_s,
                cache=services.predictions,
            )
            done = deliver_due(session, self.senders, self.policy)
        return queued, done

    def run(self, stop: threading.Event) -> None:
        """Passes every ``forward_interval_s`` until ``stop`` (:func:`service.polling.poll`)."""
        log.info("forwarding to %s", ", ".join(d.name for d in self.destinations) or "no destination (logs are only marked)")

        def step() -> bool:
            _, done = self.run_once()
            if done.failed:
                log.warning("%d delivery attempt(s) failed (see GET /forwarding)", done.failed)
            return done.delivered + done.failed >= BATCH  # more may be due

        poll(stop, step, self.services.settings.forward_interval_s, log, "forwarding pass")

    def close(self) -> None:
        self._http.close()
        if self._mqtt is not None:
            self._mqtt.close()


def run_forwarder(settings: Settings, stop: threading.Event, *, once: bool = False) -> None:
    services = make_services(settings)
    forwarder = Forwarder(services)
    try:
        if once:
            queued, done = forwarder.run_once()
            log.info("queued the events of %d log(s); delivered %d, %d attempt(s) failed", queued, done.delivered, done.failed)
        else:
            forwarder.run(stop)
    finally:
        forwarder.close()
        services.engine.dispose()
