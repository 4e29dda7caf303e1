# Stateless rollout workers: scale freely (kubectl -n rpgpe scale deploy/rpgpe-worker --replicas=20).
# Each registers its pod IP with the coordinator (--advertise $(POD_IP):50052), which calls it
# back there; a worker that goes away is dropped at the heartbeat timeout and its batches retried.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rpgpe-worker
  namespace: rpgpe
  labels:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: rpgpe
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: rpgpe
      app.kubernetes.io/component: worker
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 25%
      maxUnavailable: 25%
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rpgpe
        app.kubernetes.io/component: worker
        app.kubernetes.io/part-of: rpgpe
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Group of the Secret files below (mode 0440).
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: rpgpe
          imagePullPolicy: IfNotPresent
          command:
            - rpgpe-worker
          args:
            - --coordinator
            - rpgpe-coordinator:50051
            - --listen
            - 0.0.0.0:50052
            # The address the coordinator calls back (an IPv6 pod IP would need [brackets]).
            - --advertise
            - $(POD_IP):50052
            - --name
            - $(POD_NAME)
            # 0: one rollout thread per core of the node; set it to the CPU limit if you add one.
            - --threads
            - "0"
            - --auth-token-file
            - /etc/rpgpe/token/token
            - --tls-cert
            - /etc/rpgpe/tls/tls.crt
            - --tls-key
            - /etc/rpgpe/tls/tls.key
            - --tls-ca
            - /etc/rpgpe/tls/ca.crt
            - --tls-server-name
            - rpgpe-coordinator
            - --health-listen
            - 0.0.0.0:8081
          env:
            - name: POD_IP
              valueFrom:
                fieldRef:
                  fieldPath: status.podIP
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: rollout
              containerPort: 50052
              protocol: TCP
            - name: health
              containerPort: 8081
              protocol: TCP
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop:
                - ALL
          volumeMounts:
            - name: token
              mountPath: /etc/rpgpe/token
              readOnly: true
            - name: tls
              mountPath: /etc/rpgpe/tls
              readOnly: true
      volumes:
        - name: token
          secret:
            secretName: rpgpe-auth
            defaultMode: 0440
        - name: tls
          secret:
            secretName: rpgpe-tls
            defaultMode: 0440
