"""MAVLink: the codec (:mod:`.wire`), transports behind one :class:`~.endpoints.Endpoint` protocol
(:mod:`.endpoints`), connection strings, the client link, non-blocking commands with ACK and retry
(:mod:`.commands`), modes and MAVLink constants as IntEnums (:mod:`.modes`), the tlog. The only
package that imports pymavlink (:mod:`.modes` does not, so pure cores may use it)."""
